"""Stable codes: the registry (``myosolid._codes``) against the source, a trigger for every raised code, and the
coverage of every validation code by a test.

* A scan of ``reference_impl/myosolid/*.py`` (the AST: ``code="..."`` arguments, ``default_code`` class
  attributes reachable by a raise without ``code=``, ``_Usage("CODE", ...)``, and the ``error [CODE]`` prints of
  the command line) must find exactly the registered raised codes (phases ``library`` and ``cli``), and every
  code it finds must be registered.
* ``TRIGGERS`` makes the library or the command line raise (print) each registered library and cli code, and
  a test keeps its keys equal to those codes: a new code without a trigger fails.
* Every validation code that is not deprecated appears in a conformance expectation, in the golden reports, or
  in ``TRIGGERED_ELSEWHERE`` with the test that triggers it (checked to exist and to name the code).
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

import myosolid as ms
from myosolid._codes import CODES, PHASES, RAISED_PHASES, VALIDATION_PHASES
from myosolid._versions import FORMAT_VERSION
from myosolid.cli import main

from .tubes import circle, zigzag_tube

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "reference_impl" / "myosolid"
CORPUS = ROOT / "tests" / "conformance"
GOLDEN = ROOT / "tests" / "data" / "golden_reports.json"
BOX = CORPUS / "valid" / "box_minimal.myosolid.json"
UPPER_SNAKE = re.compile(r"^[A-Z][A-Z0-9]*(_[A-Z0-9]+)*$")
CLI_PRINT = re.compile(r"error \[([A-Z][A-Z0-9_]*)\]")
RAISED = {c for c, e in CODES.items() if e.phase in RAISED_PHASES}


# ------------------------------------------------------------------------------------------------ source scan
def _name(node) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def scan_source(src: Path = SRC) -> tuple[dict[str, set[str]], dict[str, str]]:
    """Codes the package can raise or print, each with where (``file:line``), and the class default codes that no
    raise reaches (``{code: class}``).

    A class default (``default_code = "X"``, inherited by subclasses without their own) counts as raised only
    where some call of the class (or a subclass that inherits it) passes no ``code=``.
    """
    found: dict[str, set[str]] = {}
    classes: dict[str, tuple[list[str], str | None]] = {}   # name -> (base names, own default_code)
    calls_without_code: dict[str, list[str]] = {}

    def add(code, where):
        found.setdefault(code, set()).add(where)

    for path in sorted(src.glob("*.py")):
        text = path.read_text(encoding="utf-8")
        tree = ast.parse(text, filename=str(path))
        for node in ast.walk(tree):
            where = f"{path.name}:{getattr(node, 'lineno', 0)}"
            if isinstance(node, ast.ClassDef):
                own = None
                for stmt in node.body:
                    targets = stmt.targets if isinstance(stmt, ast.Assign) else \
                        [stmt.target] if isinstance(stmt, ast.AnnAssign) else []
                    if any(isinstance(t, ast.Name) and t.id == "default_code" for t in targets) and \
                            isinstance(stmt.value, ast.Constant) and isinstance(stmt.value.value, str):
                        own = stmt.value.value
                classes[node.name] = ([_name(b) for b in node.bases], own)
            elif isinstance(node, ast.Call):
                for k in node.keywords:
                    if k.arg == "code" and isinstance(k.value, ast.Constant) and isinstance(k.value.value, str):
                        add(k.value.value, where)
                name = _name(node.func)
                if name == "_Usage" and node.args and isinstance(node.args[0], ast.Constant):
                    add(node.args[0].value, f"{where} (_Usage)")
                if name and not any(k.arg == "code" for k in node.keywords):
                    calls_without_code.setdefault(name, []).append(where)
        if path.name == "cli.py":
            for n, line in enumerate(text.splitlines(), 1):
                for m in CLI_PRINT.finditer(line):
                    add(m.group(1), f"cli.py:{n} (printed)")

    def default_of(name, seen=()):
        if name not in classes or name in seen:
            return None
        bases, own = classes[name]
        if own is not None:
            return own
        return next((d for b in bases if (d := default_of(b, (*seen, name))) is not None), None)

    unreachable = {}
    for name, (_, own) in classes.items():
        if own is None:
            continue
        users = [c for c in classes if default_of(c) == own and (c == name or classes[c][1] is None)]
        sites = [w for c in users for w in calls_without_code.get(c, [])]
        if sites:
            for w in sites:
                add(own, f"{w} (default of {name})")
        else:
            unreachable[own] = name
    return found, unreachable


@pytest.fixture(scope="module")
def scanned():
    return scan_source()


class TestRegistry:
    def test_the_scan_sees_every_kind_of_site(self, scanned):
        found, unreachable = scanned
        for code, how in (("RECONSTRUCT_FOLDED", "_reconstruct.py"), ("OUTPUT_IS_INPUT", "(_Usage)"),
                          ("FILE_UNWRITABLE", "(printed)"), ("PARAMETER_INVALID", "(default of ParameterError)"),
                          ("DOCUMENT_INVALID", "(default of DocumentError)"), ("KNOT_COUNT", "_basis.py")):
            assert any(how in w for w in found.get(code, ())), (code, how)
        assert "MYOSOLID_ERROR" in unreachable   # every MyosolidError(...) passes a code

    def test_every_raised_code_is_registered(self, scanned):
        found, _ = scanned
        missing = {c: sorted(w) for c, w in found.items() if c not in CODES}
        assert not missing, f"raised but not in reference_impl/myosolid/_codes.py: {missing}"

    def test_no_dead_entries(self, scanned):
        found, unreachable = scanned
        dead = sorted(RAISED - set(found))
        assert not dead, (f"registered as library/cli but raised nowhere: {dead} (class defaults no raise "
                          f"reaches: {sorted(unreachable)})")

    def test_raised_codes_are_well_formed(self, scanned):
        found, _ = scanned
        assert all(UPPER_SNAKE.match(c) for c in found), sorted(c for c in found if not UPPER_SNAKE.match(c))
        prose = (ROOT / "spec" / FORMAT_VERSION / "format.md").read_text(encoding="utf-8")
        assert set(VALIDATION_PHASES).isdisjoint(RAISED_PHASES) and set(PHASES) == {*VALIDATION_PHASES,
                                                                                        *RAISED_PHASES}
        for c in CODES.values():
            assert c.phase in PHASES, c.code
            if c.phase in RAISED_PHASES:
                assert c.severity == "error" and not c.deprecated, c.code
                assert "{" not in c.template and "}" not in c.template, c.code  # a description, not a format
                assert f'<a id="{c.anchor}"></a>' in prose, c.code

    @pytest.mark.parametrize("edit", ["knot_nan", "degree_zero", "knots_decreasing", "control_point_nan"])
    def test_validation_reports_carry_validation_codes(self, edit):
        # the validator builds bases and solids with the library, which raises KNOT_NOT_FINITE, DEGREE_INVALID,
        # KNOT_DECREASING, CONTROL_POINT_NOT_FINITE on these; its report holds validation codes only
        doc = json.loads(BOX.read_text(encoding="utf-8"))
        s = doc["solids"][0]
        if edit == "knot_nan":
            s["knots"]["u"][1] = float("nan")
        elif edit == "degree_zero":
            s["degree"][0] = 0
        elif edit == "knots_decreasing":
            s["knots"]["u"] = s["knots"]["u"][::-1]
        else:
            s["control_points"]["data"][0] = float("nan")
        report = ms.validate_document(doc)
        assert not report.valid and all(CODES[c].phase in VALIDATION_PHASES for c in report.codes()), \
            report.codes()


# --------------------------------------------------------------------------------------------------- triggers
# CODE -> (trigger, how it is observed). A trigger gets (tmp_path, monkeypatch) and
#   "api":      raises a MyosolidError from the Python API (its .code is checked);
#   exit (int): runs the command line, which prints "[CODE]" on stderr and returns that exit status;
#   "printed":  returns what a subprocess printed: the code (for what needs a fresh process).
TRIGGERS: dict[str, tuple] = {}


def trigger(code: str, how="api"):
    def deco(fn):
        assert code not in TRIGGERS, code
        TRIGGERS[code] = (fn, how)
        return fn
    return deco


def _muscle(solid, **solids):
    return ms.Muscle(solids={"m": ms.SolidRecord("m", solid, fibre_group="whole"),
                             **{k: ms.SolidRecord(k, s, fibre_group="posterior") for k, s in solids.items()}})


# class defaults
@trigger("PARAMETER_INVALID")
def _(tmp, mp):
    ms.cylinder(radius=-1.0)


@trigger("SHAPE_INVALID")
def _(tmp, mp):
    ms.box().evaluate(np.zeros((4, 2)))


@trigger("DOCUMENT_INVALID")
def _(tmp, mp):
    # valid, but not under strict: warnings only (no provenance, frame axes, ...), so no error code to carry
    p = ms.save(_muscle(ms.box((1.0, 1.0, 1.0), shape=(2, 2, 2), degree=1)), tmp / "m.myosolid.json")
    report = ms.validate_file(p, strict=True)
    assert not report.valid and report.counts["error"] == 0 and report.counts["warning"]
    ms.load(p, strict=True)


# bases and solids
@trigger("DEGREE_INVALID")
def _(tmp, mp):
    ms.BSplineBasis(0, [0.0, 1.0])


@trigger("KNOT_NOT_FINITE")
def _(tmp, mp):
    ms.BSplineBasis(1, [0.0, 0.0, np.nan, 1.0, 1.0])


@trigger("PARAMETER_NOT_FINITE")
def _(tmp, mp):
    ms.box().jacobian([[0.5, np.nan, 0.5]])


@trigger("PARAMETER_OUT_OF_DOMAIN")
def _(tmp, mp):
    ms.box().evaluate([[0.5, 0.5, 1.5]])


@trigger("CONTROL_POINT_NOT_FINITE")
def _(tmp, mp):
    s = ms.box()
    cp = np.array(s.control_points)
    cp[1, 2, 3, 0] = np.inf
    s.with_control_points(cp)


@trigger("ELEVATION_UNCLAMPED")
def _(tmp, mp):
    ms.BSplineBasis(2, ms.uniform_knots(5, 2, clamped=False)).elevated(1)


@trigger("TRANSFER_NOT_EXACT")
def _(tmp, mp):
    cubic = ms.BSplineBasis(3, ms.uniform_knots(4, 3))
    ms.transfer_matrix(cubic, ms.BSplineBasis(1, ms.uniform_knots(4, 1)))   # a cubic is no polyline


# reconstruction: meshes
@trigger("MESH_UNREADABLE")
def _(tmp, mp):
    (tmp / "bad.stl.xz").write_bytes(b"not xz at all")
    ms.read_mesh(tmp / "bad.stl.xz")


@trigger("MESH_TOO_LARGE")
def _(tmp, mp):
    from myosolid import _contours
    (tmp / "ball.stl").write_bytes(trimesh.creation.icosphere(subdivisions=1).export(file_type="stl"))
    mp.setitem(_contours.MESH_LIMITS, "bytes", 1000)   # 80 triangles are 4084 bytes
    ms.read_mesh(tmp / "ball.stl")


@trigger("MESH_EMPTY")
def _(tmp, mp):
    (tmp / "empty.stl").write_text("solid empty\nendsolid empty\n")
    ms.read_mesh(tmp / "empty.stl")


@trigger("MESH_NOT_FINITE")
def _(tmp, mp):
    ball = trimesh.creation.icosphere(subdivisions=1)
    ball.vertices[3] = np.nan
    (tmp / "nan.ply").write_bytes(ball.export(file_type="ply"))
    ms.read_mesh(tmp / "nan.ply")


@trigger("MESH_NOT_CLOSED")
def _(tmp, mp):
    cube = trimesh.creation.box((1, 1, 1))
    cube.faces = cube.faces[:-2]
    cube.export(tmp / "open.stl")
    ms.read_mesh(tmp / "open.stl")


@trigger("MESH_MULTIPLE_BODIES")
def _(tmp, mp):
    two = trimesh.util.concatenate([trimesh.creation.icosphere(subdivisions=1),
                                    trimesh.creation.icosphere(subdivisions=1).apply_translation([5.0, 0, 0])])
    (tmp / "two.stl").write_bytes(two.export(file_type="stl"))
    ms.read_mesh(tmp / "two.stl")


# reconstruction: contours and bundles
@trigger("CONTOUR_TOO_FEW")
def _(tmp, mp):
    ms.ContourCVSF([np.eye(3)] * 2)


@trigger("CONTOUR_MULTI_LOOP")
def _(tmp, mp):
    side = trimesh.creation.box((5, 5, 30)).apply_translation((30, 0, 20))
    ms.slice_mesh(trimesh.util.concatenate([trimesh.creation.box((20, 20, 100)), side]), 10.0, multi_loop="refuse")


@trigger("CONTOUR_BRANCHING_UNSUPPORTED")
def _(tmp, mp):
    from myosolid._contours import slice_branches
    bar = trimesh.creation.box((20, 20, 100)).apply_translation((0, 0, 50))
    fork = trimesh.boolean.difference([bar, trimesh.creation.box((6, 40, 60)).apply_translation((0, 0, 100))])
    side = trimesh.creation.box((8, 8, 60)).apply_translation((40, 0, 40))     # a piece joined to nothing
    slice_branches(trimesh.util.concatenate([fork, side]), 10.0)


@trigger("CONTOUR_DEGENERATE")
def _(tmp, mp):
    flat = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])   # collinear: no area
    ms.ContourCVSF([flat + [0, 0, z] for z in (0.0, 10.0, 20.0)], ring_points=12)


@trigger("CONTOUR_ORDER")
def _(tmp, mp):
    ms.ContourCVSF([circle(z) for z in (0.0, 20.0, 10.0)], ring_points=12)


@trigger("BUNDLES_UNREADABLE")
def _(tmp, mp):
    ms.read_bundles(tmp / "missing.csv")


@trigger("BUNDLES_INVALID")
def _(tmp, mp):
    (tmp / "b.csv").write_text("a,b\n1,2\n")
    ms.read_bundles(tmp / "b.csv")


@trigger("BUNDLES_TOO_FEW")
def _(tmp, mp):
    ms.BundleCVSF(np.zeros((2, 3)), np.ones((2, 3)))


@trigger("BUNDLES_DEGENERATE")
def _(tmp, mp):
    ends = circle(0.0, n=8)
    ms.BundleCVSF(ends, ends.copy())   # bundles that start where they end: one centroid for both ends


@trigger("BUNDLES_NOT_OUTER")
def _(tmp, mp):
    outer = circle(0.0, n=12)
    starts = np.vstack([outer, outer[::3] * [0.4, 0.4, 1.0]])   # four bundles at 40 % depth among twelve outer
    ms.BundleCVSF(starts, starts + [0.0, 0.0, 80.0])


@trigger("ORIGIN_UNKNOWN")
def _(tmp, mp):
    ms.reconstruct_mesh(trimesh.creation.cylinder(radius=5.0, height=50.0), spacing=10.0, origin="proximal",
                        report=False)   # no frame: nothing says which end of z is proximal


@trigger("RECONSTRUCT_FOLDED")
def _(tmp, mp):
    # a closed tube whose section jumps 30 mm sideways every 10 mm (6 times its radius): the fitted solid folds
    zigzag = zigzag_tube()
    assert zigzag.is_watertight and zigzag.body_count == 1
    ms.reconstruct_mesh(zigzag, spacing=10.0, shape="uniform", report=False)


# measured fibres: tracts
def _tract_csv(tmp, rows, name="t.csv"):
    (tmp / name).write_text("tract,x,y,z\n" + "".join(f"{r}\n" for r in rows))
    return tmp / name


def _straight_tracts(n=4):
    a = np.linspace(-6.0, 6.0, n)
    return [np.column_stack([np.full(21, x), np.full(21, y), np.linspace(-40.0, 40.0, 21)]) for x in a for y in a]


@trigger("TRACTS_UNREADABLE")
def _(tmp, mp):
    ms.read_tracts(tmp / "missing.tck")


@trigger("TRACTS_FORMAT")
def _(tmp, mp):
    ms.read_tracts(_tract_csv(tmp, ["a,0,0,0"], name="t.xyz"))


@trigger("TRACTS_TOO_LARGE")
def _(tmp, mp):
    from myosolid._tracts import TRACT_LIMITS

    mp.setitem(TRACT_LIMITS, "max_tracts", 1)
    ms.read_tracts(_tract_csv(tmp, ["a,0,0,0", "a,0,0,1", "b,0,0,0", "b,0,0,1"]))


@trigger("TRACTS_INVALID")
def _(tmp, mp):
    ms.read_tracts(_tract_csv(tmp, ["a,0,0,one"]))


@trigger("TRACTS_NOT_FINITE")
def _(tmp, mp):
    ms.read_tracts(_tract_csv(tmp, ["a,0,0,inf"]))


@trigger("TRACTS_EMPTY")
def _(tmp, mp):
    ms.read_tracts(_tract_csv(tmp, ["a,0,0,0", "b,0,0,1"]))


@trigger("TRACTS_UNITS")
def _(tmp, mp):
    ms.read_tracts(_tract_csv(tmp, ["a,0,0,0", "a,0,0,0.001", "a,0,0,0.002"]))   # metres


@trigger("TRACTS_OUTSIDE")
def _(tmp, mp):
    box = trimesh.creation.box((40.0, 40.0, 100.0))
    ms.clean_tracts(ms.Tracts([t + 500.0 for t in _straight_tracts()], ["a"] * 16), box, [0, 0, 1])


@trigger("TRACTS_NONE_KEPT")
def _(tmp, mp):
    box = trimesh.creation.box((40.0, 40.0, 100.0))
    ms.clean_tracts(ms.Tracts(_straight_tracts(), ["a"] * 16), box, [0, 0, 1], min_length_mm=500.0)


@trigger("TRACTS_TOO_FEW")
def _(tmp, mp):
    ms.TractCVSF(_straight_tracts()[:3])


@trigger("TRACTS_DEGENERATE")
def _(tmp, mp):
    ms.TractCVSF([t * [1.0, 0.0, 1.0] for t in _straight_tracts()])   # every mid point on the line y = 0


@trigger("TRACTS_FOLDED")
def _(tmp, mp):
    from myosolid._fibre_solids import fibre_solids

    # tracts that all cross the plane x = 0 a third of the way along: a box through them must fold
    lines = []
    for t in _straight_tracts():
        a = t[0, 0]
        s = np.linspace(0.0, 1.0, len(t))
        lines.append(np.column_stack([a - 3 * a * s, t[:, 1], t[:, 2]]))
    tracts = ms.Tracts(lines, ["a"] * len(lines))
    fibre_solids(ms.CleanedTracts(tracts, np.arange(len(lines)), np.zeros((len(lines), 2)),
                                  np.full((len(lines), 2, 3), np.nan), {}))


# nesting and deformation
@trigger("NESTING_OUTSIDE")
def _(tmp, mp):
    ms.embed(ms.box((1.0, 1.0, 1.0), origin=(100.0, 100.0, 100.0), shape=(2, 2, 2), degree=1),
             ms.box((10.0, 10.0, 10.0), shape=(2, 2, 2), degree=1))


@trigger("NO_COMMON_POINTS")
def _(tmp, mp):
    ms.link_common_points(np.zeros((4, 3)), np.full((4, 3), 100.0))


@trigger("VOLUME_NOT_ADJUSTABLE")
def _(tmp, mp):
    s = ms.cylinder()
    ms.preserve_volume(s, fixed=np.ones(s.shape, dtype=bool), target=2.0)


@trigger("REFIT_AXIS_SPLIT")
def _(tmp, mp):
    s = ms.cylinder(shape=(4, 8, 6))
    fit = ms.Fit.for_solid(s)
    samples = s.evaluate(fit.sample_parameters)
    samples[1] += 1.0                 # sample (0, 1, 1): one axis copy moved alone
    fit.refit(samples)


@trigger("SAMPLE_NOT_FINITE")
def _(tmp, mp):
    s = ms.cylinder(shape=(4, 8, 6))
    fit = ms.Fit.for_solid(s)
    samples = s.evaluate(fit.sample_parameters)
    samples[100] = np.nan
    fit.refit(samples)


@trigger("REFIT_FOLDED")
def _(tmp, mp):
    s = ms.cylinder(shape=(4, 8, 6))
    fit = ms.Fit.for_solid(s)
    samples = s.evaluate(fit.sample_parameters)
    i = np.ravel_multi_index((2, 3, 3), s.shape)
    fit.solid(fit.move_samples(samples, [i], [samples[i] * [-3.0, -3.0, 1.0]]), certify=True)


# exports
@trigger("EXPORT_SUFFIX_MISMATCH")
def _(tmp, mp):
    ms.export(_muscle(ms.box(shape=(2, 2, 2), degree=1)), "stl", tmp / "m.obj")


@trigger("EXPORT_ELEMENT_INVERTED")
def _(tmp, mp):
    from myosolid._volmesh import muscle_mesh
    s = ms.box((10.0, 10.0, 20.0), shape=(2, 2, 3), degree=1)
    cp = np.array(s.control_points)
    cp[:, :, 1, 2] = 25.0                 # the middle layer above the top one: w folds back
    muscle_mesh(_muscle(s.with_control_points(cp)), (2, 2, 2), max_cells=200)


@trigger("EXPORT_VOLUME_UNRESOLVED")
def _(tmp, mp):
    from myosolid._export import adequate_boundary
    adequate_boundary(ms.cylinder(10.0, 20.0), (2, 3, 2), max_faces=100)   # a triangle around is 17 % off


@trigger("EXPORT_AXES")
def _(tmp, mp):
    # a compartment whose fibres stop (dV/dw = 0) on its plane w = 1/2, where a cell centre of the body lies:
    # that cell's fibre direction is 0/0, which no format may write (VTU here; FEBio's read-back checks it too)
    body = ms.box((8.0, 8.0, 8.0), shape=(2, 2, 2), degree=1)
    comp = ms.box((4.0, 4.0, 4.0), origin=(2.0, 2.0, 2.0), shape=(2, 2, 5), degree=(1, 1, 3))
    cp = np.array(comp.control_points)
    cp[..., 2] = [2.0, 4.0, 4.0, 4.0, 6.0]     # z(w) = 4 + 16 (w - 1/2)^3
    comp = comp.with_control_points(cp)
    muscle = ms.Muscle(solids={"m": ms.SolidRecord("m", body, fibre_group="whole"),
                               "c": ms.SolidRecord("c", comp, fibre_group="posterior")},
                       nesting=[ms.embed(comp, body, child_id="c", parent_id="m")])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # the 0/0
        for fmt in ("vtu", "inp", "msh"):
            with pytest.raises(ms.MyosolidError) as info:
                ms.export(muscle, fmt, tmp / f"m.{fmt}", resolution=(3, 3, 3))
            assert info.value.code == "EXPORT_AXES" and not (tmp / f"m.{fmt}").exists()
        ms.export(muscle, "feb", tmp / "m.feb", resolution=(3, 3, 3))


@trigger("EXPORT_MTU_LENGTH")
def _(tmp, mp):
    from myosolid._simulators import ankle_model
    ankle_model(_muscle(ms.cylinder(10.0, 40.0)), mtu_length_m=40.0)   # mm, not m


@trigger("EXPORT_MUSCLE_INVALID")
def _(tmp, mp):
    # a spindle: its fibres bulge out to 65 mm over a 40 mm belly, so a muscle-tendon length of 40.1 mm leaves a
    # negative tendon slack length
    from myosolid._simulators import ankle_model
    s = ms.cylinder(10.0, 40.0, shape=(3, 8, 5), degree=2)
    cp = np.array(s.control_points)
    cp[..., :2] *= np.array([1.0, 3.0, 5.0, 3.0, 1.0])[None, None, :, None]
    ankle_model(_muscle(s.with_control_points(cp)), mtu_length_m=0.0401, n_fibres=50)


# USD plugin and sources
@trigger("USD_EXTENSION")
def _(tmp, mp):
    ms.export_usd(_muscle(ms.box(shape=(2, 2, 2), degree=1)), tmp / "m.obj")


@trigger("USD_PLUGIN_MISSING")
def _(tmp, mp):
    from myosolid import _usd
    mp.setitem(_usd._state, "registered", False)
    mp.setattr(_usd, "plugin_path", lambda: tmp)   # an install without the plugin's files
    ms.usd_register()


@trigger("USD_PRIM_NAME")
def _(tmp, mp):
    from myosolid._names import prim_name
    prim_name("")


@trigger("USD_REGISTER_TOO_LATE", "printed")
def _(tmp, mp):
    code = textwrap.dedent("""
        from pxr import Usd
        Usd.Stage.CreateInMemory().DefinePrim('/x', 'Xform')   # USD builds its schema registry here
        import myosolid
        try:
            myosolid.usd_register()
        except myosolid.MyosolidError as exc:
            print(exc.code)
    """)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          timeout=60).stdout


@trigger("USD_SCHEMA_GENERATION")
def _(tmp, mp):
    from myosolid import _usd
    (tmp / "plugin").mkdir()
    (tmp / "plugin" / "schema.usda").write_text("#usda 1.0\nthis is not a schema\n")
    mp.setattr(_usd, "plugin_path", lambda: tmp / "plugin")
    _usd.generate_schema(tmp / "out")


@trigger("SOURCE_NOT_FOUND")
def _(tmp, mp):
    from myosolid import _catalogue
    mp.setattr(_catalogue, "__file__", str(tmp / "site-packages" / "myosolid" / "_catalogue.py"))  # installed
    mp.chdir(tmp)                                                                                  # elsewhere
    _catalogue.catalogue_root()


# command-line usage errors
@trigger("OUTPUT_IS_INPUT", 2)
def _(tmp, mp):
    doc = tmp / "m.myosolid.json"
    doc.write_bytes(BOX.read_bytes())
    return main(["validate", str(doc), "-o", str(doc)])


@trigger("FILE_UNWRITABLE", 1)
def _(tmp, mp):
    (tmp / "a-file").write_text("")
    return main(["export", str(BOX), "--to", "stl", "--resolution", "1", "1", "1", "-o",
                 str(tmp / "a-file" / "m.stl")])


class TestTriggers:
    def test_every_raised_code_has_a_trigger(self):
        assert set(TRIGGERS) == RAISED, (f"no trigger: {sorted(RAISED - set(TRIGGERS))}; "
                                         f"not a registered library/cli code: {sorted(set(TRIGGERS) - RAISED)}")

    @pytest.mark.parametrize("code", sorted(TRIGGERS))
    def test_trigger(self, code, tmp_path, monkeypatch, capsys):
        fn, how = TRIGGERS[code]
        if how == "api":
            with pytest.raises(ms.MyosolidError) as info:
                fn(tmp_path, monkeypatch)
            assert info.value.code == code, f"{info.value.code}: {info.value}"
        elif how == "printed":
            assert fn(tmp_path, monkeypatch).strip() == code
        else:
            status = fn(tmp_path, monkeypatch)
            err = capsys.readouterr().err
            assert f"[{code}]" in err and status == how, (status, err)

    # the command line prints library codes too, with the exit status the spec and the module say
    CLI = {"PARAMETER_INVALID": (["export", str(BOX), "--to", "stl", "--kind", "tet", "-o", "{tmp}/m.stl"], 2),
           "EXPORT_SUFFIX_MISMATCH": (["export", str(BOX), "--to", "stl", "-o", "{tmp}/m.obj"], 2),
           "FILE_UNREADABLE": (["info", "{tmp}/missing.myosolid.json"], 2),
           "SOURCE_NOT_FOUND": (["demo", "-o", "{tmp}/demo"], 1),
           "USD_EXTENSION": (["animate", str(BOX), "--pull-insertion", "1", "-o", "{tmp}/m.usdz"], 2)}

    @pytest.mark.parametrize("code", sorted(CLI))
    def test_the_command_line_prints_codes(self, code, tmp_path, monkeypatch, capsys):
        from myosolid import cli
        if code == "SOURCE_NOT_FOUND":
            monkeypatch.setattr(cli, "__file__", str(tmp_path / "site-packages" / "myosolid" / "cli.py"))
            monkeypatch.chdir(tmp_path)
        argv, status = self.CLI[code]
        assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == status
        assert f"[{code}]" in capsys.readouterr().err

    def test_every_code_the_command_line_names_is_run(self):
        text = (SRC / "cli.py").read_text(encoding="utf-8")
        named = set(CLI_PRINT.findall(text)) | set(re.findall(r'_Usage\("([A-Z][A-Z0-9_]*)"', text))
        run = set(self.CLI) | {c for c, (_, how) in TRIGGERS.items() if isinstance(how, int)}
        assert named <= run, sorted(named - run)


# ------------------------------------------------------------------------------------ validation code coverage
# Validation codes that no conformance case or golden report holds, each with the test that triggers it
# (file::function; checked to exist and to name the code).
TRIGGERED_ELSEWHERE = {
    "FILE_UNREADABLE": "tests/test_format.py::test_unreadable_file",
    "INTERNAL_CHECK_ERROR": "tests/test_format.py::test_internal_error",
    "SCHEMA_OTHER": "tests/test_format.py::test_unmapped_schema_keyword",
    "USD_UNREADABLE": "tests/test_usd.py::test_not_a_muscle",
    "USD_NOT_MYOSOLID": "tests/test_usd.py::test_not_a_muscle",
    "USD_VALIDATOR": "tests/test_usd.py::test_not_a_muscle",
    "USD_COMPOSITION_REFUSED": "tests/test_usd.py::test_untrusted_files_are_refused",
    "USD_ASSET_OUTSIDE": "tests/test_usd.py::test_untrusted_files_are_refused",
    "USD_SCHEMA_CHECK": "tests/test_usd.py::test_broken_stages_give_codes",
    "USD_VALIDATOR_WARNING": "tests/test_usd.py::test_validator_warnings_keep_their_severity",
}
# Validation codes whose conformance case is being written: {code: "TODO(name): where it will be"}. An entry whose
# code has reached the corpus fails test_pending_entries_are_still_pending, so that it is deleted.
PENDING: dict[str, str] = {}


def _codes_in(node):
    if isinstance(node, dict):
        for k, v in node.items():
            if k == "code" and isinstance(v, str):
                yield v
            elif k == "codes" and isinstance(v, list):
                yield from (c[0] for c in v if isinstance(c, list) and c and isinstance(c[0], str))
            else:
                yield from _codes_in(v)
    elif isinstance(node, list):
        for v in node:
            yield from _codes_in(v)


def _expected_codes() -> set[str]:
    out = set()
    for p in sorted(CORPUS.glob("*/*.expected.json")):
        out |= set(_codes_in(json.loads(p.read_text(encoding="utf-8"))))
    return out


def _function(ref: str):
    """The source text of the function ``tests/FILE.py::NAME`` (a method of any class too), or None."""
    path, _, name = ref.partition("::")
    text = (ROOT / path).read_text(encoding="utf-8")
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == name:
            return ast.get_source_segment(text, node)
    return None


class TestValidationCoverage:
    def test_every_validation_code_is_triggered(self):
        golden = set(_codes_in(json.loads(GOLDEN.read_text(encoding="utf-8"))))
        live = {c for c, e in CODES.items() if e.phase in VALIDATION_PHASES and not e.deprecated}
        missing = live - _expected_codes() - golden - set(TRIGGERED_ELSEWHERE) - set(PENDING)
        assert not missing, (f"validation codes that nothing triggers: {sorted(missing)}; add a case to "
                             "tests/conformance/generate.py (or, if no document file can hold it, name the test that "
                             "triggers it in TRIGGERED_ELSEWHERE in tests/test_codes.py)")

    @pytest.mark.parametrize("code", sorted(TRIGGERED_ELSEWHERE))
    def test_named_tests_exist_and_name_their_code(self, code):
        ref = TRIGGERED_ELSEWHERE[code]
        assert CODES[code].phase in VALIDATION_PHASES, code
        source = _function(ref)
        assert source is not None, f"{ref} does not exist"
        assert code in source, f"{ref} does not name {code}"

    def test_named_tests_are_only_for_codes_no_case_holds(self):
        in_corpus = sorted(set(TRIGGERED_ELSEWHERE) & _expected_codes())
        assert not in_corpus, f"now in the conformance corpus: remove {in_corpus} from TRIGGERED_ELSEWHERE"

    def test_pending_entries_are_still_pending(self):
        done = sorted(set(PENDING) & _expected_codes())
        assert not done, f"now in the conformance corpus: remove {done} from PENDING in tests/test_codes.py"
        assert set(PENDING) <= set(CODES)
