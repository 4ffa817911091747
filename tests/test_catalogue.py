"""The catalogue: rebuilt byte for byte, strict-valid, provenance, calibrated architecture, its files."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

import myosolid as ms
from myosolid._catalogue import build_catalogue
from myosolid._validate import schema_path

ROOT = Path(__file__).resolve().parents[1]
MUSCLES = ROOT / "muscles"
ENTRIES = ["vhm-right-soleus", "vhf-right-soleus"]


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory):
    out = tmp_path_factory.mktemp("catalogue")
    return out, build_catalogue(out)


class TestCatalogue:
    def test_rebuild_is_byte_for_byte(self, rebuilt):
        out, index = rebuilt
        committed = sorted(p.relative_to(MUSCLES) for p in MUSCLES.glob("*-*/*") if p.is_file())
        fresh = sorted(p.relative_to(out) for p in out.glob("*-*/*") if p.is_file())
        assert committed == fresh
        for rel in committed + [Path("index.json")]:
            assert (MUSCLES / rel).read_bytes() == (out / rel).read_bytes(), f"{rel} differs: run myosolid catalogue build"

    def test_index_validates_and_checksums_match(self):
        index = json.loads((MUSCLES / "index.json").read_text())
        jsonschema.validate(index, json.loads(schema_path("catalogue").read_text()))
        import hashlib
        for e in index["entries"]:
            for name, digest in e["files"].items():
                assert hashlib.sha256((MUSCLES / e["id"] / name).read_bytes()).hexdigest() == digest
        assert [e["id"] for e in index["entries"]] == ENTRIES
        assert index["refused"][0]["id"] == "bodyparts3d-right-soleus"
        assert index["refused"][0]["code"] == "RECONSTRUCT_FOLDED"

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_entry_is_strict_valid_with_provenance(self, entry):
        doc = MUSCLES / entry / f"{entry}.myosolid.json"
        report = ms.validate_file(doc, strict=True)
        assert report.counts == {"error": 0, "warning": 0, "info": 0, "hint": 0}
        m = ms.load(doc)
        assert m.units == "mm" and m.provenance["license"] == "CC-BY-4.0"
        assert "Andreassen" in m.provenance["attribution"]
        assert any("modelled" in s for s in m.provenance["modelled"])
        assert {s.get("kind") for s in m.provenance["sources"]} == {"real", "modelled"}
        assert sorted(m.fibre_groups()) == ["anterior", "marginal", "posterior", "whole"]
        assert {n.parent for n in m.nesting} == {"whole"} and len(m.nesting) == 5
        for rec in m.solids.values():
            assert rec.solid.jacobian_certificate().positive

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_architecture_is_calibrated(self, entry):
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        arch = ms.architecture(m, n_fibres=1000)["groups"]
        vol = {g: arch[g]["volume_mm3"] for g in ("posterior", "anterior", "marginal")}
        share = (vol["posterior"] + vol["marginal"]) / sum(vol.values())
        assert abs(share - 0.80) < 0.02                        # Bolsterlee 2018: 80 +/- 5 %
        post = arch["posterior"]["attachment_angle_deg"]["origin"]["mean"]
        ant = arch["anterior"]["attachment_angle_deg"]["origin"]["mean"]
        assert abs(post - ant - 12.0) < 1.5                      # posterior about 12 degrees above anterior
        mean = (post * (vol["posterior"] + vol["marginal"]) + ant * vol["anterior"]) / sum(vol.values())
        assert abs(mean - 31.0) < 1.5                            # 31 +/- 3 degrees
        lf = np.average([arch[g]["fibre_length_mm"]["mean"] for g in vol], weights=list(vol.values()))
        assert 15.0 < lf < 50.0                                  # reported beside 37 +/- 8 mm
        readme = (MUSCLES / entry / "README.md").read_text()
        assert "Bolsterlee" in readme and "Modelled, not measured" in readme

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_files_open(self, entry):
        import trimesh
        d = MUSCLES / entry
        for view in ("posterior", "lateral"):
            assert (d / f"{entry}_{view}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        scene = trimesh.load(d / f"{entry}.glb", force="scene")
        assert len(scene.geometry) == 6
        report = ms.validate_usd(d / f"{entry}.usdc")
        assert report.counts["error"] == 0 and report.counts["warning"] == 0
