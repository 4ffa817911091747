"""Format 1.0: conformance corpus, schema, canonical load/save, validator robustness, CLI."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracles import random_muscle as _random_muscle

import myosolid as ms
from myosolid import _validate as V
from myosolid._versions import FORMAT_VERSION
from myosolid.cli import main

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT / "tests" / "conformance"
CASES = sorted(CORPUS.glob("*/*.expected.json"))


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

    def test_internal_error_of_a_nesting_link(self, monkeypatch):
        """A nesting link's axis check that cannot run is reported at the link; the solids' checks stand."""
        axis_split = V._axis_split

        def boom(lattice):
            if sys._getframe(1).f_code.co_name == "_check_nesting":
                raise RuntimeError("deliberate")
            return axis_split(lattice)
        monkeypatch.setattr(V, "_axis_split", boom)
        r = V.validate_file(CORPUS / "valid" / "nested_samples.myosolid.json")
        assert [(i.code, i.pointer) for i in r.issues] == [("INTERNAL_CHECK_ERROR", "/nesting/0")]
        assert "deliberate" in r.issues[0].message

    def test_unmapped_schema_keyword(self):
        class Err:
            validator, validator_value, absolute_path, instance, message, schema = "dependentRequired", {}, [], {}, \
                "needs b when a", {}
        col = V.Collector()
        V._map_schema_error(Err(), col, newer_minor=False)
        assert [i.code for i in col.items.values()] == ["SCHEMA_OTHER"]


class TestSpecAndSchema:
    def test_spec_is_fresh(self):
        r = subprocess.run([sys.executable, str(ROOT / "spec" / "generate.py"), "--check"], capture_output=True,
                           text=True)
        assert r.returncode == 0, r.stdout + r.stderr

    def test_every_spec_link_resolves(self):
        """Links to a spec file's anchor (``format.md#x``, ``(#x)``) name an ``<a id>`` that exists there."""
        import re
        spec = ROOT / "spec" / FORMAT_VERSION
        ids = {f.name: set(re.findall(r'<a id="([^"]+)"></a>', f.read_text())) for f in spec.glob("*.md")}
        checked = 0
        for f in [*spec.glob("*.md"), CORPUS / "README.md", ROOT / "validators" / "README.md", ROOT / "README.md"]:
            for target, anchor in re.findall(r"\]\(([^)#\s]*)#([^)\s]+)\)", f.read_text()):
                name = Path(target).name if target else f.name
                if name in ids:
                    assert anchor in ids[name], f"{f.name}: {target}#{anchor}"
                    checked += 1
        assert checked > 150

    def test_revision_is_stated_alike(self):
        """The spec's revision line and its #changes, the corpus README, the changelog and the reader's
        ``SPEC_REVISION`` name one revision."""
        from myosolid._versions import SPEC_REVISION
        prose = (ROOT / "spec" / FORMAT_VERSION / "format.md").read_text()
        assert f"\nRevision {SPEC_REVISION} (" in prose
        assert f"\n**{SPEC_REVISION}** (" in prose.split('<a id="changes"></a>')[1]
        assert f"(revision {SPEC_REVISION})" in (CORPUS / "README.md").read_text().splitlines()[0]
        assert f"format revision {SPEC_REVISION}" in (ROOT / "CHANGELOG.md").read_text()

    def test_every_code_has_an_anchor(self):
        prose = (ROOT / "spec" / FORMAT_VERSION / "format.md").read_text()
        for c in ms.CODES.values():
            assert f'<a id="{c.anchor}"></a>' in prose, \
                f"{c.code}: its rule's anchor <a id=\"{c.anchor}\"></a> is not in spec/{FORMAT_VERSION}/format.md; " \
                "write the rule there"

    def test_schemas_are_valid_and_versioned(self):
        for name in ("document", "strict", "report", "catalogue"):
            schema = json.loads(V.schema_path(name).read_text())
            jsonschema.Draft202012Validator.check_schema(schema)
            assert f"/{FORMAT_VERSION}/" in schema["$id"] and schema["$id"].startswith("https://")
            assert V.schema_path(name).parent.name == FORMAT_VERSION

    def test_schema_is_resolved_locally(self, monkeypatch):
        import urllib.request

        def no_network(*a, **k):
            raise AssertionError("the validator reached for the network")
        monkeypatch.setattr(urllib.request, "urlopen", no_network)
        V._validators.cache_clear()
        assert V.validate_file(CORPUS / "valid" / "nested.myosolid.json", strict=True).valid

    def test_spec_example_validates(self):
        assert V.validate_file(ROOT / "spec" / FORMAT_VERSION / "examples" / "minimal.myosolid.json", strict=True).valid


def _case_docs():
    """(name, document path, expectation) of every corpus case, documents parsed by Python's json."""
    for exp_path in CASES:
        exp = json.loads(exp_path.read_text())
        doc = exp_path.with_name(exp_path.name.replace(".expected.json", ".myosolid.json"))
        yield f"{exp_path.parent.name}/{exp_path.name.split('.')[0]}", doc, exp


class TestSchemaVerdicts:
    """The published schemas judge every case as its expectation says (``schema_valid``, stated by hand in
    the generator), with Python's jsonschema and with ajv in strict mode; unknown members are allowed."""

    def _published(self, name):
        from referencing import Registry, Resource
        schemas = {n: json.loads((ROOT / "schema" / FORMAT_VERSION / f"{n}.schema.json").read_text())
                   for n in ("document", "strict")}
        reg = Registry().with_resources((s["$id"], Resource.from_contents(s)) for s in schemas.values())
        # patterns with ECMA-262 semantics, as JSON Schema asks (Python's `$` also matches before a final newline)
        cls = jsonschema.validators.extend(jsonschema.Draft202012Validator, {"pattern": V._ecma_pattern})
        return cls(schemas[name], registry=reg)

    def test_jsonschema_agrees(self):
        doc_v, strict_v = self._published("document"), self._published("strict")
        checked = 0
        for name, path, exp in _case_docs():
            assert "schema_valid" in exp, name
            codes = {c for c, _ in exp["codes"]}
            if any(c.startswith("SCHEMA_") and c != "SCHEMA_UNKNOWN_MEMBER" for c in codes):
                assert exp["schema_valid"] is False, name      # a schema error means the schema refuses it
            if exp["schema_valid"] is None:
                continue
            doc = json.loads(path.read_text())
            assert doc_v.is_valid(doc) == exp["schema_valid"], name
            if "strict_schema_valid" in exp:
                assert strict_v.is_valid(doc) == exp["strict_schema_valid"], name
            checked += 1
        assert checked >= 55

    def test_ajv_strict_compiles_and_agrees(self):
        from solvers import ajv_verdicts
        cases = list(_case_docs())
        plain = ajv_verdicts([p for _, p, _ in cases])
        strict = ajv_verdicts([p for _, p, e in cases if "strict_schema_valid" in e], strict_profile=True)
        for name, path, exp in cases:
            got = plain[str(path)]
            if exp["schema_valid"] is None:
                continue                        # refused before the schema (ajv's JSON.parse may accept it)
            assert got["parsed"] and got["valid"] == exp["schema_valid"], (name, got)
            if "strict_schema_valid" in exp:
                assert strict[str(path)]["valid"] == (exp["schema_valid"] and exp["strict_schema_valid"]), name
        # the unknown member of a 1.0 document and the new member of a newer minor version are allowed
        assert plain[str(CORPUS / "valid" / "unknown_member.myosolid.json")]["valid"]
        assert plain[str(CORPUS / "valid" / "newer_minor.myosolid.json")]["valid"]
        # ajv's strict numbers refuse the overflow that JSON.parse turns into Infinity
        assert not plain[str(CORPUS / "invalid" / "overflow.myosolid.json")]["valid"]

    def test_ajv_accepts_the_catalogue(self):
        from solvers import ajv_verdicts
        docs = sorted((ROOT / "muscles").glob("*/*.myosolid.json")) + [
            ROOT / "spec" / FORMAT_VERSION / "examples" / "minimal.myosolid.json"]
        got = ajv_verdicts(docs, strict_profile=True)
        assert all(v["valid"] for v in got.values()), got


def _oracle_basis(knots, p, periodic, x, deriv):
    """Values (deriv 0) or first derivatives (deriv 1) of all basis functions at normalised x, by the textbook
    recursion and derivative formula, from the document's knots alone (tests/oracles.py)."""
    from oracles import cox_de_boor, normalise, periodic_unrolled
    t = np.asarray(knots, dtype=float)
    if periodic:
        ext, fmap, n = periodic_unrolled(t, p)
        tn, x = normalise(ext, t[0], t[-1]), x - np.floor(x)
        funcs = [(m, fmap[m]) for m in range(n + p)]
    else:
        n = t.size - p - 1
        tn = normalise(t, t[p], t[n])
        x = min(x, np.nextafter(1.0, 0.0))
        funcs = [(i, i) for i in range(n)]
    row = np.zeros(n)
    for m, j in funcs:
        if deriv == 0:
            row[j] += cox_de_boor(tn, p, m, x)
        else:
            d1, d2 = tn[m + p] - tn[m], tn[m + p + 1] - tn[m + 1]
            a = p / d1 * cox_de_boor(tn, p - 1, m, x) if d1 > 0 else 0.0
            b = p / d2 * cox_de_boor(tn, p - 1, m + 1, x) if d2 > 0 else 0.0
            row[j] += a - b
    return row


def _gauss_volume(entry) -> float:
    """Volume of a document's solid by tensor Gauss-Legendre quadrature of det J (oracle bases) on every span."""
    deg, per = [int(d) for d in entry["degree"]], entry["periodic"]     # 2.0 is an integer too
    cp = np.asarray(entry["control_points"]["data"], dtype=float).reshape([int(n) for n in
                                                                           entry["control_points"]["shape"]])
    rows = []
    for a, axis in enumerate("uvw"):
        t = np.asarray(entry["knots"][axis], dtype=float)
        lo, hi = (t[0], t[-1]) if per[a] else (t[deg[a]], t[t.size - deg[a] - 1])
        br = np.unique((t[(t >= lo) & (t <= hi)] - lo) / (hi - lo))
        g, wts = np.polynomial.legendre.leggauss(3 * deg[a])
        xs = np.concatenate([(br[i] + br[i + 1]) / 2 + (br[i + 1] - br[i]) / 2 * g for i in range(br.size - 1)])
        ws = np.concatenate([(br[i + 1] - br[i]) / 2 * wts for i in range(br.size - 1)])
        rows.append((np.array([_oracle_basis(t, deg[a], per[a], x, 0) for x in xs]),
                     np.array([_oracle_basis(t, deg[a], per[a], x, 1) for x in xs]), ws))
    (Bu, Du, wu), (Bv, Dv, wv), (Bw, Dw, ww) = rows
    xu = np.einsum("ai,bj,ck,ijkd->abcd", Du, Bv, Bw, cp)
    xv = np.einsum("ai,bj,ck,ijkd->abcd", Bu, Dv, Bw, cp)
    xw = np.einsum("ai,bj,ck,ijkd->abcd", Bu, Bv, Dw, cp)
    det = np.einsum("abcd,abcd->abc", xu, np.cross(xv, xw))
    return float(np.einsum("abc,a,b,c->", det, wu, wv, ww))


class TestVectors:
    """The implementers' test vectors (valid/*.vectors.json) agree with an oracle that reads only the document:
    the textbook recursion for points and Jacobians, Gauss quadrature for the volume."""

    VECTORS = sorted(CORPUS.glob("valid/*.vectors.json"))

    def test_every_valid_case_has_vectors(self):
        valid = {p.name.split(".")[0] for p in CORPUS.glob("valid/*.myosolid.json")}
        assert valid == {p.name.split(".")[0] for p in self.VECTORS}

    @pytest.mark.parametrize("path", VECTORS, ids=lambda p: p.name.split(".")[0])
    def test_vectors_match_the_oracle(self, path):
        vec = json.loads(path.read_text())
        doc = json.loads(path.with_name(path.name.replace(".vectors.json", ".myosolid.json")).read_text())
        entries = {s["id"]: s for s in doc["solids"]}
        assert set(vec["solids"]) == set(entries)
        for sid, v in vec["solids"].items():
            e = dict(entries[sid], degree=[int(d) for d in entries[sid]["degree"]])
            cp = np.asarray(e["control_points"]["data"], dtype=float).reshape([int(n) for n in
                                                                               e["control_points"]["shape"]])
            scale = float(np.ptp(cp.reshape(-1, 3), axis=0).max())
            params = np.asarray(v["parameters"])
            assert params.shape == (125, 3)
            for n in range(0, 125, 7):
                B = [[_oracle_basis(e["knots"][ax], e["degree"][a], e["periodic"][a], params[n, a], d)
                      for d in (0, 1)] for a, ax in enumerate("uvw")]
                x = np.einsum("i,j,k,ijkd->d", B[0][0], B[1][0], B[2][0], cp)
                cols = [np.einsum("i,j,k,ijkd->d", *(B[a][1 if a == c else 0] for a in range(3)), cp)
                        for c in range(3)]
                J = np.stack(cols, axis=-1)                           # J[i][a] = d x_i / d p_a
                np.testing.assert_allclose(v["points"][n], x, rtol=0, atol=1e-11 * scale)
                np.testing.assert_allclose(v["jacobians"][n], J, rtol=0, atol=1e-9 * scale)
                assert v["det_j"][n] == pytest.approx(np.linalg.det(J), rel=1e-9, abs=1e-9 * scale ** 3)
            assert v["volume_mm3"] == pytest.approx(_gauss_volume(e), rel=1e-12)
            assert v["certificate"] in ("positive", "undecided")
        if "undecided" in path.name:
            assert all(v["certificate"] == "undecided" for v in vec["solids"].values())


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
            assert all(np.array_equal(x, y) for x, y in zip(got.solid.knots, rec.solid.knots, strict=True))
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

    def test_format_reports_every_invalid_document_and_rewrites_the_rest(self, tmp_path, capsys):
        bad = [tmp_path / f"bad{n}.myosolid.json" for n in range(2)]
        for b, case in zip(bad, ("left_handed", "knot_count"), strict=True):
            b.write_bytes((CORPUS / "invalid" / f"{case}.myosolid.json").read_bytes())
        good = tmp_path / "good.myosolid.json"
        good.write_text(json.dumps(json.loads((CORPUS / "valid" / "tube.myosolid.json").read_text())))
        before = [b.read_bytes() for b in bad]
        assert main(["format", "--check", str(tmp_path)]) == 1
        err = capsys.readouterr().err
        assert all(f"{b}: not checked (invalid)" in err for b in bad)    # both, not only the first
        assert main(["format", str(tmp_path)]) == 1                    # the invalid ones stay as they are
        assert [b.read_bytes() for b in bad] == before
        assert main(["format", "--check", str(good)]) == 0             # the valid one was rewritten

    def test_save_refuses_nan_and_leaves_nothing(self, tmp_path):
        muscle = _random_muscle(np.random.default_rng(2))
        rec = next(iter(muscle.solids.values()))
        rec.fit_report = {"residual": float("nan")}
        target = tmp_path / "x.myosolid.json"
        target.write_text("previous")
        with pytest.raises(ms.MyosolidError) as info:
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
        assert info.value.code == "KNOT_COUNT"
        assert [(i.code, i.pointer) for i in info.value.report.issues if i.severity == "error"] == [
            ("KNOT_COUNT", "/solids/0/knots/u")]          # where, from the report, not from the message text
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
    DEPTH = inspect.signature(ms.BSplineSolid.jacobian_certificate).parameters["max_refinements"].default

    @settings(max_examples=150, deadline=None)
    @given(data=st.data())
    def test_mutations_never_raise_and_stay_bounded(self, data):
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
        certificates = []
        real = ms.BSplineSolid.jacobian_certificate

        def counted(solid, **kwargs):
            cert = real(solid, **kwargs)
            nodes = int(np.prod([b.n_spans * 3 * b.degree for b in solid.bases]))
            certificates.append((nodes, cert.refinements))
            return cert

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(ms.BSplineSolid, "jacobian_certificate", counted)
            report = V.validate_document(doc)
        assert isinstance(report, V.Report)
        assert all(i.code in ms.CODES for i in report.issues)
        # Bounded work, not wall-clock time (a timing here would flake on a loaded machine; speed is measured by
        # benchmarks/bench_format.py and the 10,000-mutant campaign benchmarks/fuzz_documents.py): at most one
        # det J certificate per solid, each within the node budget and the default refinement depth.
        solids = doc.get("solids")
        assert len(certificates) <= (len(solids) if isinstance(solids, list) else 0)
        assert all(nodes <= V.CERTIFY_BUDGET and depth <= self.DEPTH for nodes, depth in certificates), certificates
        assert sum(nodes for nodes, _ in certificates) <= V.CERTIFY_DOCUMENT_BUDGET

    @pytest.mark.parametrize("mode", ["bogus", "auto:abc", "auto:", "auto:-5", "auto:\u00b2", "auto:1e6", None])
    def test_a_bad_certify_mode_is_refused_before_work(self, mode, tmp_path, capsys):
        path = CORPUS / "valid" / "nested.myosolid.json"
        for call in (lambda: ms.validate_file(path, certify=mode), lambda: V.validate_bytes(b"{}", certify=mode),
                     lambda: V.validate_document({}, certify=mode)):
            with pytest.raises(ms.ParameterError, match=r"^certify\b") as info:
                call()
            assert info.value.code == "PARAMETER_INVALID"
        if mode is not None:
            with pytest.raises(SystemExit) as exit_info:
                main(["validate", str(path), "--certify", mode])
            assert exit_info.value.code == 2 and "need auto, all, none or auto:N" in capsys.readouterr().err

    def test_the_document_budget_is_twice_a_solids(self, tmp_path):
        """Three solids of N certificate nodes under auto:N: two are proven, the third is sampled and says why."""
        base = ms.cylinder(10.0, 40.0)
        solids = {f"s{i}": ms.SolidRecord(f"s{i}", base.with_control_points(base.control_points + [30.0 * i, 0, 0]))
                  for i in range(3)}
        path = ms.save(ms.Muscle(solids=solids), tmp_path / "three.myosolid.json")
        nodes = int(np.prod([b.n_spans * 3 * b.degree for b in base.bases]))
        rep = ms.validate_file(path, certify=f"auto:{nodes}")
        got = [(i.code, i.pointer) for i in rep.issues if i.code.startswith("JACOBIAN")]
        assert got == [("JACOBIAN_NOT_CERTIFIED", "/solids/2/control_points")]
        assert f"0 left of the document's {2 * nodes:,}" in rep.issues[[i.code for i in rep.issues].index(
            "JACOBIAN_NOT_CERTIFIED")].message
        assert V.CERTIFY_DOCUMENT_BUDGET == V.DOCUMENT_BUDGET_SOLIDS * V.CERTIFY_BUDGET
        # with room for all three, none is sampled
        assert not [i for i in ms.validate_file(path, certify=f"auto:{2 * nodes}").issues
                    if i.code.startswith("JACOBIAN")]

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

    @staticmethod
    def _action_step(action: str, step_id: str) -> str:
        """The shell script of one step of the composite action (its ``run: |`` block)."""
        lines = action.splitlines()
        start = next(n for n, line in enumerate(lines) if line.strip() == f"id: {step_id}")
        at = next(n for n in range(start, len(lines)) if lines[n].strip() == "run: |")
        indent = len(lines[at + 1]) - len(lines[at + 1].lstrip())
        body = []
        for line in lines[at + 1:]:
            if line.strip() and len(line) - len(line.lstrip()) < indent:
                break
            body.append(line[indent:])
        return "\n".join(body)

    @pytest.mark.parametrize("paths,status", [("good", 0), ("bad", 1), ("empty", 2)])
    def test_action_runs_the_validator(self, tmp_path, paths, status):
        action = (ROOT / "validators" / "action.yml").read_text()
        assert "using: composite" in action
        work = tmp_path / "repo"
        (work / "good").mkdir(parents=True)
        (work / "bad").mkdir()
        (work / "empty").mkdir()
        (work / "good" / "m.myosolid.json").write_bytes((CORPUS / "valid" / "tube.myosolid.json").read_bytes())
        (work / "bad" / "m.myosolid.json").write_bytes((CORPUS / "invalid" / "left_handed.myosolid.json").read_bytes())
        script = self._action_step(action, "run")
        script = script.replace("${{ inputs.paths }}", paths).replace("${{ inputs.strict }}", "true")
        assert "${{" not in script
        out = tmp_path / "github_output"
        env = dict(os.environ, GITHUB_OUTPUT=str(out), PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
        r = subprocess.run(["bash", "-e", "-c", script], cwd=work, env=env, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == status, r.stdout + r.stderr
        outputs = dict(line.split("=", 1) for line in out.read_text().splitlines())
        sarif = json.loads((work / outputs["sarif"]).read_text())
        junit = ET.parse(work / outputs["junit"]).getroot()
        results = sarif["runs"][0]["results"]
        if status == 1:
            assert [x["ruleId"] for x in results] == ["JACOBIAN_NEGATIVE"]
            loc = results[0]["locations"][0]["physicalLocation"]
            assert loc["region"]["startLine"] >= 1 and loc["artifactLocation"]["uri"].endswith("m.myosolid.json")
            assert sarif["runs"][0]["tool"]["driver"]["rules"][0]["helpUri"].startswith("https://")
            assert junit.find(".//failure") is not None
        else:
            assert results == [] and junit.find(".//failure") is None

    @pytest.mark.parametrize("version", ["", "myosolid @ git+https://example.org/m@abc"])
    def test_action_installs_from_its_own_repository_by_default(self, tmp_path, version):
        action = (ROOT / "validators" / "action.yml").read_text()
        assert 'default: ""' in action[action.index("  version:"):]
        script = self._action_step(action, "install").replace("${{ inputs.version }}", version)
        script = script.replace("${{ github.action_path }}", str(ROOT / "validators"))
        fake = tmp_path / "bin"
        fake.mkdir()
        (fake / "python").write_text(f'#!/bin/sh\nprintf "%s\\n" "$@" > {tmp_path / "argv"}\n')
        (fake / "python").chmod(0o755)
        r = subprocess.run(["bash", "-e", "-c", script], env=dict(os.environ, PATH=f"{fake}:{os.environ['PATH']}"),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        argv = (tmp_path / "argv").read_text().splitlines()
        assert argv[:3] == ["-m", "pip", "install"]
        target = argv[-1]
        if version:
            assert target == version
        else:   # the repository the action lives in: the folder above validators/, a buildable project
            assert (Path(target) / "pyproject.toml").is_file() and Path(target).resolve() == ROOT


class TestLoadingEntryPoints:
    """Every way of loading a document refuses a bad one with a DocumentError that carries the report."""

    def _check(self, call, code):
        with pytest.raises(ms.DocumentError) as info:
            call()
        assert info.value.code == code and code in info.value.report.codes(), info.value.report.codes()
        assert not info.value.report.valid

    def test_load_from_document_and_import_usd(self, tmp_path):
        bad = CORPUS / "invalid" / "left_handed.myosolid.json"
        self._check(lambda: ms.load(bad), "JACOBIAN_NEGATIVE")
        self._check(lambda: ms.load(tmp_path / "missing.myosolid.json"), "FILE_UNREADABLE")
        self._check(lambda: ms.from_document(json.loads(bad.read_text())), "JACOBIAN_NEGATIVE")
        self._check(lambda: ms.from_document([1, 2]), "JSON_NOT_OBJECT")
        not_usd = tmp_path / "x.usda"
        not_usd.write_text("not usd at all\n")
        self._check(lambda: ms.import_usd(not_usd), "USD_UNREADABLE")
        self._check(lambda: ms.import_usd(tmp_path / "missing.usdc"), "USD_UNREADABLE")
        # a valid document in every entry point
        good = CORPUS / "valid" / "nested.myosolid.json"
        assert set(ms.from_document(json.loads(good.read_text())).solids) == {"whole", "inner"}
        p = ms.export_usd(ms.load(good), tmp_path / "ok.usda", lods={"low": (2, 8, 8)}, n_fibres=4)
        assert set(ms.import_usd(p).solids) == {"whole", "inner"}
