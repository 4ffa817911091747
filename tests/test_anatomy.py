"""The anatomical rules of the validator, on a good catalogue entry mutated into each known defect."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

import myosolid as ms

ENTRY = Path(__file__).resolve().parents[1] / "muscles" / "vhf-right-soleus" / "vhf-right-soleus.myosolid.json"


@pytest.fixture(scope="module")
def good():
    return json.loads(ENTRY.read_text())


def _codes(doc) -> set:
    report = ms.validate_document(doc, strict=True)
    return {i.code for i in report.issues if i.severity == "error"}


def _solid(doc, sid):
    return next(s for s in doc["solids"] if s["id"] == sid)


class TestAnatomy:
    def test_the_good_entry_is_clean(self, good):
        assert _codes(copy.deepcopy(good)) == set()

    def test_origin_on_the_wrong_side(self, good):
        doc = copy.deepcopy(good)  # the old VHF defect: w = 0 at the heel. Same solids, frame read the other way up
        doc["frame"]["axes"]["z"] = "inferior"
        assert _codes(doc) == {"ORIGIN_SENSE"}
        doc["muscle"]["origin"] = "distal"  # declared distal: consistent again
        assert _codes(doc) == set()

    def test_reversed_compartment_fibres(self, good):
        doc = copy.deepcopy(good)
        s = _solid(doc, "posterior")
        cp = np.asarray(s["control_points"]["data"]).reshape(s["control_points"]["shape"])
        cp = cp[::-1, :, ::-1]  # w reversed (fibres insertion to origin); u reversed too, to stay right-handed
        s["control_points"]["data"] = cp.ravel().tolist()
        s["knots"]["u"], s["knots"]["w"] = ([1.0 - k for k in s["knots"][a][::-1]] for a in "uw")
        s.pop("architecture_report")
        assert "FIBRES_AGAINST_PARENT" in _codes(doc)

    def test_missing_compartment_leaves_a_gap(self, good):
        doc = copy.deepcopy(good)
        doc["solids"] = [s for s in doc["solids"] if s["id"] != "posterior"]
        doc["nesting"] = [n for n in doc["nesting"] if n["child"] != "posterior"]
        assert _codes(doc) == {"COMPARTMENTS_VOLUME", "COMPARTMENTS_GAP"}

    def test_duplicated_compartment_overlaps(self, good):
        doc = copy.deepcopy(good)
        twin = copy.deepcopy(_solid(doc, "posterior"))
        twin["id"] = "posterior_twin"
        doc["solids"].append(twin)
        link = copy.deepcopy(next(n for n in doc["nesting"] if n["child"] == "posterior"))
        link["child"] = "posterior_twin"
        doc["nesting"].append(link)
        assert {"COMPARTMENTS_VOLUME", "COMPARTMENTS_OVERLAP"} <= _codes(doc)

    def test_impossible_architecture_report(self, good):
        doc = copy.deepcopy(good)  # the old VHF numbers: 131-143 deg and a negative PCSA
        rep = _solid(doc, "posterior")["architecture_report"]
        rep["pennation_line_of_action_deg"]["mean"] = 137.0
        rep["pcsa_mm2"]["with_pennation"] = -5409.0
        assert _codes(doc) == {"ARCHITECTURE_INVALID", "ARCHITECTURE_MISMATCH"}

    def test_architecture_report_that_disagrees(self, good):
        doc = copy.deepcopy(good)
        rep = _solid(doc, "anterior_lateral_1")["architecture_report"]
        rep["fibre_length_mm"]["mean"] *= 1.01
        report = ms.validate_document(doc, strict=True)
        bad = [i for i in report.issues if i.code == "ARCHITECTURE_MISMATCH"]
        assert len(bad) == 1 and bad[0].pointer.endswith("/architecture_report/fibre_length_mm/mean")
