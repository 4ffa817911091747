"""Documents nobody trusts: every read limit at the limit and one past it, and a slice of the hostile corpus.

The corpus (``tests/hostile.py``) is generated with a fixed seed; ``make test`` runs 1,500 mutants here and
``benchmarks/fuzz_documents.py`` runs a larger campaign. Every mutant must validate without raising, within
2 s, without ``INTERNAL_CHECK_ERROR``; a mutant that validates clean must load and save.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

import myosolid as ms
from myosolid import _validate as V
from myosolid.cli import main

from .hostile import BASES, mutants

BOX = (Path(__file__).resolve().parent / "conformance" / "valid" / "box_minimal.myosolid.json").read_text()


def _with(path: list, raw: str) -> bytes:
    """The minimal box document with the member at ``path`` replaced by raw JSON text."""
    doc = json.loads(BOX)
    node = doc
    for k in path[:-1]:
        node = node.setdefault(k, {})
    node[path[-1]] = "__RAW__"
    return json.dumps(doc).replace('"__RAW__"', raw).encode()


def _codes(data: bytes) -> list:
    return V.validate_bytes(data).codes()


class TestLimits:
    def test_depth(self):
        limit = V.LIMITS["depth"]
        ok = "[" * (limit - 2) + "]" * (limit - 2)        # inside extras.notes: the document and extras are 2
        assert "DOCUMENT_TOO_DEEP" not in _codes(_with(["extras", "notes"], ok))
        deep = "[" * (limit - 1) + "]" * (limit - 1)
        assert _codes(_with(["extras", "notes"], deep)) == ["DOCUMENT_TOO_DEEP"]

    def test_depth_ignores_brackets_in_strings(self):
        text = json.dumps("[" * 500 + '\\"{' * 200)
        assert "DOCUMENT_TOO_DEEP" not in _codes(_with(["extras", "notes"], text))

    def test_depth_scan_handles_escapes(self):
        # strings ending in escaped backslashes or holding escaped quotes, then real brackets
        body = json.dumps("x\\" * 10) + ", " + json.dumps('[[["' * 30) + ", " + "[" * 70 + "]" * 70
        data = b"[" + body.encode() + b"]"
        assert V.max_depth(data, 64) == 71

    def test_numbers(self):
        limit = V.LIMITS["number_digits"]
        assert "NUMBER_TOO_LONG" not in _codes(_with(["extras", "notes"], "7" * limit))
        assert _codes(_with(["extras", "notes"], "7" * (limit + 1))) == ["NUMBER_TOO_LONG"]
        assert _codes(_with(["extras", "notes"], "1" * 310 + ".5")) == ["JSON_NON_FINITE"]
        assert _codes(_with(["extras", "notes"], "9" * 5000)) == ["NUMBER_TOO_LONG"]   # past Python's int limit

    def test_lists(self):
        n, m = V.LIMITS["list_items"], V.LIMITS["list_containers"]
        assert "LIST_TOO_LONG" not in _codes(_with(["extras", "notes"], json.dumps([0] * n)))
        assert _codes(_with(["extras", "notes"], json.dumps([0] * (n + 1)))) == ["LIST_TOO_LONG"]
        assert "LIST_TOO_LONG" not in _codes(_with(["extras", "notes"], json.dumps([{}] * m)))
        assert _codes(_with(["solids"], json.dumps([{}] * (m + 1)))) == ["LIST_TOO_LONG"]
        solid = json.loads(BOX)["solids"][0]
        assert "LIST_TOO_LONG" not in _codes(_with(["solids"], json.dumps([solid] * V.LIMITS["solids"])))
        assert _codes(_with(["solids"], json.dumps([solid] * (V.LIMITS["solids"] + 1)))) == ["LIST_TOO_LONG"]
        t = time.perf_counter()
        assert _codes(_with(["extensions_used"], json.dumps([f"x{i}" for i in range(40_000)]))) == ["LIST_TOO_LONG"]
        assert time.perf_counter() - t < 2

    def test_values_are_counted_before_parsing(self):
        n = V.LIMITS["values"]
        filler = json.dumps([0] * 1000)       # 999 commas each; well under the list limits
        within = ", ".join([filler] * ((n - 1000) // 1000))
        assert "DOCUMENT_TOO_LARGE" not in _codes(_with(["extras", "notes"], f"[{within}]"))
        past = ", ".join([filler] * (n // 1000 + 1))
        t = time.perf_counter()
        assert _codes(_with(["extras", "notes"], f"[{past}]")) == ["DOCUMENT_TOO_LARGE"]
        assert time.perf_counter() - t < 1

    def test_a_version_string_of_a_hundred_thousand_digits(self):
        doc = json.loads(BOX)
        doc["format_version"] = "1." + "0" * 100_000
        assert V.validate_bytes(json.dumps(doc).encode()).codes() == ["VERSION_INVALID"]

    def test_lone_surrogates(self):
        issues = V.validate_bytes(_with(["extras", "notes"], '"a\\ud800b"')).issues
        assert [i.code for i in issues] == ["STRING_NOT_UNICODE"] and issues[0].pointer == "/extras/notes"
        assert "U+D800" in issues[0].message
        assert "STRING_NOT_UNICODE" not in _codes(_with(["extras", "notes"], '"\\ud83d\\ude00"'))  # a pair


# read-phase failures whose whole report, message text included, is kept in tests/data/golden_reports.json
CASES_FOR_GOLDEN = {
    "missing_colon": b'{\n  "format": "myosolid",\n  "units" "mm"\n}',
    "not_utf8": b'{"format": "myos\xffolid"}',
    "duplicate_key": b'{"format": "myosolid", "format": "myosolid"}',
    "nan": b'{"format": "myosolid", "units": NaN}',
    "overflow": b'{"format": "myosolid", "x": 1e400}',
    "too_deep": b'{"x": ' + b"[" * 80 + b"]" * 80 + b"}",
    "long_number": b'{"x": ' + b"7" * 401 + b"}",
    "surrogate": b'{"format": "myosolid", "muscle": {"name": "\\udc00"}}',
    "long_list": b'{"x": [' + b",".join([b"{}"] * 1001) + b"]}",
    "not_object": b"[1, 2]",
    "empty": b"",
}


def golden_report(name: str) -> dict:
    from myosolid._report_formats import render
    report = V.validate_bytes(CASES_FOR_GOLDEN[name], path=f"{name}.myosolid.json")
    return {"text": render([report], "text"), "issues": [
        {"code": i.code, "severity": i.severity, "pointer": i.pointer, "message": i.message, "line": i.line}
        for i in report.issues]}


class TestGoldenReports:
    """Like glTF-Validator's own tests: the messages are part of the contract, word for word."""

    @pytest.mark.parametrize("name", sorted(CASES_FOR_GOLDEN))
    def test_report_matches_golden(self, name):
        golden = json.loads((Path(__file__).parent / "data" / "golden_reports.json").read_text())
        assert golden_report(name) == golden[name]
        for issue in golden[name]["issues"]:       # no template field left unfilled
            assert not re.search(r"\{[a-z_]+\}", issue["message"]), issue


class TestHostileCorpus:
    def test_the_corpus_is_reproducible(self):
        a = [d for _, d in mutants(40, seed=3)]
        b = [d for _, d in mutants(40, seed=3)]
        assert a == b and len(set(a)) > 30 and len(BASES) >= 10

    def test_mutants_never_crash_and_clean_ones_load_and_save(self, tmp_path):
        bad = []
        clean = 0
        for label, data in mutants(1500, seed=0):
            t = time.perf_counter()
            try:
                report = V.validate_bytes(data)
            except Exception as exc:  # noqa: BLE001 - the finding is the point
                bad.append((label, f"validate raised {type(exc).__name__}: {exc}"))
                continue
            # A generous hang guard, not a speed goal: these mutants take about 3 ms each, and the grown ones
            # (up to the 256 MiB limit) about 4.5 ms per MB for the read phase's linear scans (a 250 MB mutant
            # 1.1 s), so 2 s plus 20 ms per MB only trips on a runaway check (speed is measured by
            # benchmarks/fuzz_documents.py and benchmarks/bench_format.py).
            limit = 2.0 + 0.02 * len(data) / 1e6
            if time.perf_counter() - t > limit:
                bad.append((label, f"validate took over {limit:.1f} s"))
            if "INTERNAL_CHECK_ERROR" in report.codes():
                bad.append((label, "INTERNAL_CHECK_ERROR"))
            p = tmp_path / "m.myosolid.json"
            p.write_bytes(data)
            try:
                muscle = ms.load(p)
            except ms.MyosolidError:
                if report.valid:
                    bad.append((label, "validates clean but load refuses"))
                continue
            except Exception as exc:  # noqa: BLE001
                bad.append((label, f"load raised {type(exc).__name__}: {exc}"))
                continue
            clean += 1
            try:
                ms.save(muscle, tmp_path / "out.myosolid.json")
            except Exception as exc:  # noqa: BLE001
                bad.append((label, f"save raised {type(exc).__name__}: {exc}"))
        assert not bad, bad[:10]
        assert clean > 50          # the corpus also exercises documents that stay valid
        assert sorted(p.name for p in tmp_path.iterdir()) == ["m.myosolid.json", "out.myosolid.json"]


class TestOutputs:
    @pytest.mark.parametrize("cmd", [["validate", "{doc}", "-o", "{doc}"],
                                     ["export", "{doc}", "--to", "stl", "-o", "{link}"],
                                     ["import", "{doc}", "-o", "{doc}"]])
    def test_an_output_that_is_an_input_is_refused(self, tmp_path, cmd, capsys):
        doc = tmp_path / "m.myosolid.json"
        doc.write_text(BOX)
        (tmp_path / "m.stl").symlink_to(doc)
        before = doc.read_bytes()
        args = [a.format(doc=doc, link=tmp_path / "m.stl") for a in cmd]
        assert main(args) == 2
        assert "OUTPUT_IS_INPUT" in capsys.readouterr().err
        assert doc.read_bytes() == before

    def test_format_rewrites_only_what_load_accepts(self, tmp_path, capsys):
        p = tmp_path / "d.myosolid.json"
        text = BOX.replace('"format": "myosolid",', '"format": "myosolid", "format": "myosolid",', 1)
        p.write_text(text)
        assert main(["format", str(p)]) == 1
        assert "JSON_DUPLICATE_KEY" in capsys.readouterr().err and p.read_text() == text

    def test_saves_keep_mode_and_write_through_links(self, tmp_path):
        import os
        import stat
        target = tmp_path / "real.myosolid.json"
        target.write_text("{}")
        os.chmod(target, 0o600)
        link = tmp_path / "link.myosolid.json"
        link.symlink_to(target)
        ms.save(ms.load(BASES[0]), link)
        assert link.is_symlink() and stat.S_IMODE(target.stat().st_mode) == 0o600
        assert ms.load(target).solids and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []

    def test_a_killed_save_is_swept_by_the_next(self, tmp_path):
        import os
        target = tmp_path / "m.myosolid.json"
        stale = tmp_path / ".m.myosolid.json.abc123.tmp"      # what a SIGKILL mid-write leaves
        stale.write_bytes(b"partial")
        fresh = tmp_path / ".m.myosolid.json.def456.tmp"      # a write in progress elsewhere: kept
        fresh.write_bytes(b"partial")
        os.utime(stale, (time.time() - 7200, time.time() - 7200))
        ms.save(ms.load(BASES[0]), target)
        assert not stale.exists() and fresh.exists() and ms.load(target).solids

    def test_a_device_is_not_read(self):
        t = time.perf_counter()
        assert V.validate_file("/dev/zero").codes() == ["FILE_UNREADABLE"]
        assert time.perf_counter() - t < 1

    def test_usage_errors_exit_2(self, tmp_path, capsys):
        assert main(["validate", str(tmp_path / "missing.myosolid.json")]) == 2
        assert main(["info", str(tmp_path / "missing.myosolid.json")]) == 2
        with pytest.raises(SystemExit) as info:
            main(["architecture", str(BASES[0]), "--fibres", "-5"])
        assert info.value.code == 2

    def test_a_read_only_install_caches_kernels_in_the_temporary_folder(self, tmp_path, monkeypatch):
        import os

        from myosolid._kernels import numba_cache_folder
        monkeypatch.setattr(os, "access", lambda path, mode: False)     # what a non-root user sees there
        got = numba_cache_folder(str(tmp_path), {"HOME": "/nonexistent"})
        assert got is not None and got.startswith(__import__("tempfile").gettempdir())
        assert numba_cache_folder(str(tmp_path), {"NUMBA_CACHE_DIR": "/x"}) is None
        monkeypatch.setattr(os, "access", lambda path, mode: True)
        assert numba_cache_folder(str(tmp_path), {}) is None

    def test_starts_on_a_read_only_install_without_home(self, tmp_path):
        import os
        import shutil
        import subprocess
        import sys
        pkg = Path(ms.__file__).parent
        ro = tmp_path / "site" / "myosolid"
        shutil.copytree(pkg, ro, ignore=shutil.ignore_patterns("__pycache__"))
        for d, _, files in os.walk(tmp_path / "site"):
            for f in files:
                os.chmod(os.path.join(d, f), 0o444)
            os.chmod(d, 0o555)
        env = {k: v for k, v in os.environ.items() if k not in ("HOME", "NUMBA_CACHE_DIR")}
        env.update(PYTHONPATH=str(tmp_path / "site"), HOME="/nonexistent", TMPDIR=str(tmp_path))
        try:
            script = "import myosolid as ms; print(ms.cylinder(5.0, 20.0).volume())"
            out = subprocess.run([sys.executable, "-c", script],
                                 env=env, capture_output=True, text=True, timeout=300)
        finally:
            for d, _, _ in os.walk(tmp_path / "site"):
                os.chmod(d, 0o755)
        assert out.returncode == 0, out.stderr[-2000:]
        assert float(out.stdout) > 0


class TestMeshes:
    def test_refusals_with_codes(self, tmp_path, monkeypatch):
        import lzma

        import trimesh

        from myosolid import _contours
        from myosolid._contours import read_mesh
        two = trimesh.util.concatenate([trimesh.creation.icosphere(), trimesh.creation.icosphere().apply_translation(
            [5.0, 0, 0])])
        p = tmp_path / "two.stl"
        p.write_bytes(two.export(file_type="stl"))
        with pytest.raises(ms.ReconstructionError) as info:
            read_mesh(p)
        assert info.value.code == "MESH_MULTIPLE_BODIES"
        bad = trimesh.creation.icosphere()
        bad.vertices[3] = np.nan
        q = tmp_path / "nan.ply"
        q.write_bytes(bad.export(file_type="ply"))
        with pytest.raises(ms.ReconstructionError) as info:
            read_mesh(q)
        assert info.value.code == "MESH_NOT_FINITE"
        bomb = tmp_path / "bomb.stl.xz"
        bomb.write_bytes(lzma.compress(b"solid x\n" + b" " * 20_000_000))
        assert bomb.stat().st_size < 100_000
        monkeypatch.setitem(_contours.MESH_LIMITS, "bytes", 10_000_000)
        with pytest.raises(ms.ReconstructionError) as info:
            read_mesh(bomb)
        assert info.value.code == "MESH_TOO_LARGE"

    def test_closest_points_stay_bounded_far_away(self):
        import trimesh

        from myosolid._reconstruct import closest_points
        sphere = trimesh.creation.icosphere(subdivisions=4)
        far = np.random.default_rng(0).normal(size=(3000, 3)) * 1000.0   # every triangle becomes a candidate
        p, d = closest_points(sphere, far)
        want = np.abs(np.linalg.norm(far, axis=1) - 1.0)
        assert np.allclose(d, want, atol=2e-3)                          # the icosphere is within 2e-3 of r = 1
