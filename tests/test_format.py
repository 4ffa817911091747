"""Format 1.0: conformance corpus, schema, canonical load/save, validator robustness, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import myosolid as ms
from myosolid import _validate as V
from myosolid._document import dumps, to_document
from myosolid.cli import main
from oracles import random_muscle as _random_muscle

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "conformance"
CASES = sorted(CORPUS.glob("*/*.expected.json"))
# Codes that no document file can trigger, each with the test below that does.
TRIGGERED_ELSEWHERE = {"FILE_UNREADABLE": "test_unreadable_file", "INTERNAL_CHECK_ERROR": "test_internal_error",
                       # read limits, at the limit and one past it: tests/test_hostile.py
                       "DOCUMENT_TOO_DEEP": "test_depth", "NUMBER_TOO_LONG": "test_numbers",
                       "LIST_TOO_LONG": "test_lists", "STRING_NOT_UNICODE": "test_lone_surrogates",
                       "SCHEMA_OTHER": "test_unmapped_schema_keyword",
                       # USD stages: tests/test_usd.py
                       "USD_UNREADABLE": "test_not_a_muscle", "USD_NOT_MYOSOLID": "test_not_a_muscle",
                       "USD_VALIDATOR": "test_not_a_muscle", "USD_COMPOSITION_REFUSED": "test_untrusted_files_are_refused",
                       "USD_ASSET_OUTSIDE": "test_untrusted_files_are_refused",
                       "USD_SCHEMA_CHECK": "test_broken_stages_give_codes",
                       "USD_VALIDATOR_WARNING": "test_validator_warnings_keep_their_severity",
                       # anatomy, on mutated catalogue entries: tests/test_anatomy.py
                       "ORIGIN_SENSE": "test_origin_on_the_wrong_side",
                       "FIBRES_AGAINST_PARENT": "test_reversed_compartment_fibres",
                       "COMPARTMENTS_VOLUME": "test_missing_compartment_leaves_a_gap",
                       "COMPARTMENTS_GAP": "test_missing_compartment_leaves_a_gap",
                       "COMPARTMENTS_OVERLAP": "test_duplicated_compartment_overlaps",
                       "ARCHITECTURE_INVALID": "test_impossible_architecture_report",
                       "ARCHITECTURE_MISMATCH": "test_architecture_report_that_disagrees"}


def _run_case(exp_path: Path):
    exp = json.loads(exp_path.read_text())
    doc = exp_path.with_name(exp_path.name.replace(".expected.json", ".myosolid.json"))
    opts = exp.get("options", {})
    saved = dict(V.LIMITS)
    try:
        if "document_bytes" in opts:
            V.LIMITS["document_bytes"] = opts["document_bytes"]
        certify = f"auto:{opts['certify_budget']}" if "certify_budget" in opts else "auto"
        report = V.validate_file(doc, strict=exp.get("strict", False), certify=certify,
                                 max_issues=opts.get("max_issues", 100))
    finally:
        V.LIMITS.clear()
        V.LIMITS.update(saved)
    return exp, doc, report


def _resolve(doc, pointer: str):
    node = doc
    for part in pointer.split("/")[1:]:
        part = part.replace("~1", "/").replace("~0", "~")
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


class TestConformance:
    @pytest.mark.parametrize("exp_path", CASES, ids=lambda p: f"{p.parent.name}/{p.name.split('.')[0]}")
    def test_case(self, exp_path):
        exp, doc_path, report = _run_case(exp_path)
        got = {(i.code, i.pointer) for i in report.issues}
        want = {tuple(c) for c in exp["codes"]}
        if "max_issues" in exp.get("options", {}):
            assert want <= got and report.truncated
            assert sum(report.counts.values()) > len(report.issues) - 1  # counts include what was left out
        else:
            assert got == want
        assert report.valid == exp.get("valid", False)
        if exp.get("valid_without_strict"):
            assert V.validate_file(doc_path).valid
        # every pointer resolves in its document
        try:
            doc = json.loads(doc_path.read_text())
        except ValueError:
            return
        for i in report.issues:
            if i.pointer:
                _resolve(doc, i.pointer)

    def test_every_code_is_triggered(self):
        seen = set()
        for exp_path in CASES:
            _, _, report = _run_case(exp_path)
            seen |= set(report.codes())
        missing = set(ms.CODES) - seen - set(TRIGGERED_ELSEWHERE)
        assert not missing, f"codes no case triggers: {sorted(missing)}"

    def test_corpus_is_fresh(self):
        sys.path.insert(0, str(CORPUS))
        try:
            import generate
        finally:
            sys.path.pop(0)
        assert generate.write(check=True) == []

    def test_reports_follow_the_report_schema(self):
        reports = [_run_case(p)[2] for p in CASES[:12]]
        from myosolid._report_formats import render
        jsonschema.validate(json.loads(render(reports, "json")), json.loads(V.schema_path("report").read_text()),
                            registry=V._validators()["report"]._registry)

    def test_unreadable_file(self, tmp_path):
        r = V.validate_file(tmp_path / "missing.myosolid.json")
        assert r.codes() == ["FILE_UNREADABLE"] and not r.valid

    @pytest.mark.parametrize("data,line,column", [(b'{\n  "format": "myosolid",\n  "units" "mm"\n}', 3, 11),
                                                  (b"\x89PNG\r\n", 1, 1)])
    def test_parse_errors_say_where(self, tmp_path, data, line, column):
        p = tmp_path / "bad.myosolid.json"
        p.write_bytes(data)
        (issue,) = V.validate_file(p).issues
        assert issue.code == "JSON_PARSE_ERROR" and issue.line == line
        assert f"(line {line}, column {column})" in issue.message and "{" not in issue.message

    def test_internal_error(self, monkeypatch):
        def boom(*a, **k):
            raise RuntimeError("deliberate")
        monkeypatch.setattr(V, "_check_solid", boom)
        r = V.validate_file(CORPUS / "valid" / "box_minimal.myosolid.json")
        assert r.codes() == ["INTERNAL_CHECK_ERROR"] and "deliberate" in r.issues[0].message

    def test_unmapped_schema_keyword(self):
        class Err:
            validator, validator_value, absolute_path, instance, message, schema = "dependentRequired", {}, [], {}, \
                "needs b when a", {}
        col = V._Collector()
        V._map_schema_error(Err(), col, newer_minor=False)
        assert [i.code for i in col.items.values()] == ["SCHEMA_OTHER"]


class TestSpecAndSchema:
    def test_spec_is_fresh(self):
        r = subprocess.run([sys.executable, str(ROOT / "spec" / "generate.py"), "--check"], capture_output=True,
                           text=True)
        assert r.returncode == 0, r.stdout + r.stderr

    def test_every_code_has_an_anchor(self):
        prose = (ROOT / "spec" / "1.0" / "format.md").read_text()
        for c in ms.CODES.values():
            assert f'<a id="{c.anchor}"></a>' in prose, c.code

    def test_schemas_are_valid_and_versioned(self):
        for name in ("document", "strict", "report", "catalogue"):
            schema = json.loads(V.schema_path(name).read_text())
            jsonschema.Draft202012Validator.check_schema(schema)
            assert "/1.0/" in schema["$id"] and schema["$id"].startswith("https://")
            assert V.schema_path(name).parent.name == "1.0"

    def test_schema_is_resolved_locally(self, monkeypatch):
        import urllib.request

        def no_network(*a, **k):
            raise AssertionError("the validator reached for the network")
        monkeypatch.setattr(urllib.request, "urlopen", no_network)
        V._validators.cache_clear()
        assert V.validate_file(CORPUS / "valid" / "nested.myosolid.json", strict=True).valid

    def test_spec_example_validates(self):
        assert V.validate_file(ROOT / "spec" / "1.0" / "examples" / "minimal.myosolid.json", strict=True).valid


class TestLoadSave:
    @settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(seed=st.integers(0, 2**32 - 1))
    def test_round_trip_is_bit_exact(self, seed, tmp_path_factory):
        rng = np.random.default_rng(seed)
        muscle = _random_muscle(rng)
        d = tmp_path_factory.mktemp("rt")
        a = ms.save(muscle, d / "a.myosolid.json")
        loaded = ms.load(a)
        b = ms.save(loaded, d / "b.myosolid.json")
        assert a.read_bytes() == b.read_bytes()
        for sid, rec in muscle.solids.items():
            got = loaded.solids[sid]
            assert np.array_equal(got.solid.control_points, rec.solid.control_points)
            assert all(np.array_equal(x, y) for x, y in zip(got.solid.knots, rec.solid.knots))
            assert np.array_equal(got.sample_parameters, rec.sample_parameters)
            assert got.fit_report == rec.fit_report and got.solid.topology == rec.solid.topology

    def test_canonical_is_idempotent_and_checked(self, tmp_path, capsys):
        p = tmp_path / "m.myosolid.json"
        ms.save(_random_muscle(np.random.default_rng(1)), p)
        assert main(["format", "--check", str(p)]) == 0
        doc = json.loads(p.read_text())
        p.write_text(json.dumps(doc))  # valid but not canonical
        assert main(["format", "--check", str(p)]) == 1
        assert main(["format", str(p)]) == 0
        assert main(["format", "--check", str(p)]) == 0
        assert "not canonical" in capsys.readouterr().out

    def test_save_refuses_nan_and_leaves_nothing(self, tmp_path):
        muscle = _random_muscle(np.random.default_rng(2))
        rec = next(iter(muscle.solids.values()))
        rec.fit_report = {"residual": float("nan")}
        target = tmp_path / "x.myosolid.json"
        target.write_text("previous")
        with pytest.raises(ms.MyosolidError, match="non-finite") as info:
            ms.save(muscle, target)
        assert info.value.code == "JSON_NON_FINITE"
        assert target.read_text() == "previous"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["x.myosolid.json"]

    def test_save_failing_midway_leaves_no_partial_file(self, tmp_path, monkeypatch):
        import os

        import myosolid._atomic as atomic
        real = os.replace

        def broken(src, dst):
            raise OSError(28, "No space left on device")
        monkeypatch.setattr(atomic.os, "replace", broken)
        with pytest.raises(OSError):
            ms.save(_random_muscle(np.random.default_rng(3)), tmp_path / "y.myosolid.json")
        monkeypatch.setattr(atomic.os, "replace", real)
        assert list(tmp_path.iterdir()) == []

    def test_load_raises_with_report(self):
        with pytest.raises(ms.DocumentError) as info:
            ms.load(CORPUS / "invalid" / "knot_count.myosolid.json")
        assert info.value.code == "KNOT_COUNT" and "/solids/0/knots/u" in str(info.value)
        assert info.value.report.counts["error"] == 1

    def test_load_newer_minor_with_warning(self):
        m = ms.load(CORPUS / "valid" / "newer_minor.myosolid.json")
        assert "whole" in m.solids and m.format_version == "1.7"

    def test_loaded_solids_evaluate(self):
        m = ms.load(CORPUS / "valid" / "nested.myosolid.json")
        assert m["whole"].topology == "cylinder" and m.fibre_groups() == {"whole": ["whole"], "anterior": ["inner"]}
        link = m.nesting[0]
        assert np.abs(m["whole"].evaluate(link.parameters[1:]) - m["inner"].control_points[1:]).max() < 1e-12


_LEAVES = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=False,
                    allow_infinity=False, width=64), st.text(max_size=8), st.lists(st.integers(-3, 3), max_size=4),
                    st.just({}), st.just([]))


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:4]):
            yield from _paths(v, prefix + (i,))


class TestValidatorRobustness:
    BASE = json.loads((CORPUS / "valid" / "nested.myosolid.json").read_text())
    PATHS = [p for p in _paths(BASE) if p]

    @settings(max_examples=150, deadline=None)
    @given(data=st.data())
    def test_mutations_never_raise_and_stay_fast(self, data):
        import copy
        doc = copy.deepcopy(self.BASE)
        for _ in range(data.draw(st.integers(1, 3))):
            path = data.draw(st.sampled_from(self.PATHS))
            node = doc
            try:
                for part in path[:-1]:
                    node = node[part]
                action = data.draw(st.sampled_from(["replace", "delete", "duplicate"]))
                if action == "delete" and isinstance(node, dict):
                    node.pop(path[-1], None)
                elif action == "duplicate" and isinstance(node, list) and node:
                    node.append(copy.deepcopy(node[0]))
                else:
                    node[path[-1]] = data.draw(_LEAVES)
            except (KeyError, IndexError, TypeError):
                continue
        t = time.perf_counter()
        report, _ = V.validate_document(doc)
        assert time.perf_counter() - t < 1.0
        assert isinstance(report, V.Report)
        assert all(i.code in ms.CODES for i in report.issues)

    @settings(max_examples=60, deadline=None)
    @given(raw=st.binary(max_size=200))
    def test_random_bytes(self, raw):
        r = V.validate_bytes(raw)
        assert not r.valid or raw.strip().startswith(b"{")


class TestCli:
    def test_validate_exit_codes_and_formats(self, tmp_path, capsys):
        valid = str(CORPUS / "valid" / "cylinder_with_samples.myosolid.json")
        invalid = str(CORPUS / "invalid" / "knot_count.myosolid.json")
        assert main(["validate", valid]) == 0
        assert main(["validate", valid, invalid]) == 1
        assert main(["validate", str(CORPUS / "valid" / "unknown_member.myosolid.json"), "--strict"]) == 1
        assert main(["validate", str(tmp_path)]) == 2  # nothing to validate
        capsys.readouterr()
        assert main(["validate", invalid, "--format", "json"]) == 1
        report = json.loads(capsys.readouterr().out)
        assert report["reports"][0]["issues"][0]["code"] == "KNOT_COUNT"
        assert main(["validate", invalid, valid, "--format", "junit"]) == 1
        suite = ET.fromstring(capsys.readouterr().out)
        assert suite.get("tests") == "2" and suite.get("failures") == "1"
        assert main(["validate", invalid, "--format", "sarif"]) == 1
        sarif = json.loads(capsys.readouterr().out)
        assert sarif["version"] == "2.1.0" and sarif["runs"][0]["results"][0]["ruleId"] == "KNOT_COUNT"

    def test_validate_folder_recursively(self, capsys):
        assert main(["validate", str(CORPUS / "valid"), "--format", "json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert len(out["reports"]) == len(list((CORPUS / "valid").glob("*.myosolid.json")))

    def test_validate_writes_report_file(self, tmp_path, capsys):
        out = tmp_path / "report.xml"
        assert main(["validate", str(CORPUS / "valid"), "--format", "junit", "-o", str(out)]) == 0
        assert ET.parse(out).getroot().tag == "testsuite"

    def test_info(self, capsys):
        path = str(CORPUS / "valid" / "nested.myosolid.json")
        assert main(["info", path, "--json"]) == 0
        info = json.loads(capsys.readouterr().out)
        assert [s["id"] for s in info["solids"]] == ["whole", "inner"]
        assert info["solids"][0]["lattice"] == [4, 6, 4] and info["solids"][0]["volume_mm3"] > 0
        assert main(["info", path]) == 0
        assert "solid whole: cylinder, lattice 4x6x4" in capsys.readouterr().out

    def test_info_on_invalid_gives_code_not_traceback(self, capsys):
        assert main(["info", str(CORPUS / "invalid" / "knot_decreasing.myosolid.json")]) == 1
        err = capsys.readouterr().err
        assert "[KNOT_DECREASING]" in err and "Traceback" not in err


class TestValidatorsForOtherProjects:
    def test_hook_copies_agree_and_commands_exist(self):
        root_hooks = (ROOT / ".pre-commit-hooks.yaml").read_text()
        assert root_hooks == (ROOT / "validators" / "pre-commit-hooks.yaml").read_text()
        entries = [line.split("entry:", 1)[1].strip() for line in root_hooks.splitlines() if "entry:" in line]
        assert entries == ["myosolid validate", "myosolid validate --strict", "myosolid format --check"]
        for entry in entries:
            args = entry.split()[1:] + [str(CORPUS / "valid" / "cylinder_with_samples.myosolid.json")]
            assert main(args) == 0

    def test_action_runs_the_validator(self):
        action = (ROOT / "validators" / "action.yml").read_text()
        assert "using: composite" in action and "myosolid validate" in action and "--format sarif" in action
