"""USD: the Myosolid schema, export with previews, lossless import, and validation of USD stages.

The schema (``schema/usd/1.1``) is codeless: a typed ``MyosolidBSplineSolid``
prim (a ``Boundable``; TfType ``MyosolidSchemaBSplineSolid``), a
single-apply ``MyosolidNestingAPI`` and a multiple-apply ``MyosolidLinkAPI``
(format 1.1 links, instance ``link<N>`` on solid a). Hosts find the plugin folder with the
pxr-free :func:`plugin_path`; scripts call :func:`register` before any stage is
used. An exported file reads in any USD runtime: every attribute is authored,
the solid falls back to ``Xform``, and preview geometry (a boundary ``Mesh``
with a level-of-detail variant set, fibres as ``BasisCurves``, the samples as
``Points`` and the exact boundary faces as guide ``NurbsPatch``es) sits under
each solid with an authored, padded ``extent``.

What the typed attributes do not hold (header, muscle, frame, provenance,
extras, reports) travels as canonical JSON strings, so JSON -> USD -> JSON gives
the same document, control points bit-exact, in usda and usdc alike.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ._atomic import replacing
from ._codes import CODES
from ._document import Muscle, SolidRecord, build_muscle, canonical_order, document_error, to_document
from ._errors import MyosolidError, ParameterError
from ._fit import Fit
from ._names import identifier, prim_name
from ._outputs import SUFFIXES
from ._solid import axis_spread
from ._tolerances import DEFAULT_TOLERANCES

__all__ = ["plugin_path", "register", "export_usd", "import_usd", "time_samples", "validate_usd", "generate_schema",
           "USD_PRIM_TYPE"]

USD_PRIM_TYPE = "MyosolidBSplineSolid"
NESTING_API = "MyosolidNestingAPI"
LINK_API = "MyosolidLinkAPI"      # multiple-apply on solid a, instance link<N> (N: 1-based place in the links)
_NS = "myosolid:"
_state = {"registered": False}


def plugin_path() -> Path:
    """The folder holding the schema's ``plugInfo.json`` (for ``PXR_PLUGINPATH_NAME``); imports no pxr."""
    return Path(__file__).resolve().parent / "schemas" / "usd" / "1.1"


def register() -> None:
    """Register the Myosolid schema with USD in this process.

    Must run before any stage is opened or the schema registry is used (USD
    builds its prim definitions once). Called later it raises
    ``USD_REGISTER_TOO_LATE`` instead of leaving prims silently typeless; a
    host that loads plugins from ``PXR_PLUGINPATH_NAME`` needs no call at all.
    An install that lacks the plugin's files raises ``USD_PLUGIN_MISSING``.
    """
    from pxr import Plug, Usd

    if _state["registered"]:
        return
    missing = [n for n in ("plugInfo.json", "generatedSchema.usda") if not (plugin_path() / n).is_file()]
    if missing:
        raise MyosolidError(f"the Myosolid USD schema plugin is incomplete: {' and '.join(missing)} not found in "
                            f"{plugin_path()}; reinstall myosolid", code="USD_PLUGIN_MISSING")
    Plug.Registry().RegisterPlugins(str(plugin_path()))
    if Usd.SchemaRegistry().FindConcretePrimDefinition(USD_PRIM_TYPE) is None:
        raise MyosolidError("the Myosolid USD schema was registered after USD built its schema registry; call "
                            "myosolid.usd_register() before opening any stage, or set PXR_PLUGINPATH_NAME to "
                            f"{plugin_path()} before importing pxr", code="USD_REGISTER_TOO_LATE")
    _state["registered"] = True
    _register_validators()


def generate_schema(outdir) -> list[Path]:
    """Run usdGenSchema (codeless) on ``schema.usda`` into ``outdir``; placeholders resolved for a resource plugin."""
    import subprocess
    import sys

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    src = plugin_path() / "schema.usda"
    with tempfile.TemporaryDirectory() as tmp:
        r = subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", str(src), tmp], capture_output=True,
                           text=True)
        if r.returncode != 0:
            raise MyosolidError(f"usdGenSchema failed: {r.stderr[-2000:]}", code="USD_SCHEMA_GENERATION")
        info = (Path(tmp) / "plugInfo.json").read_text()
        import re
        info = re.sub(r'\n[ \t]*"LibraryPath": "@PLUG_INFO_LIBRARY_PATH@",[ \t]*', "", info)
        info = info.replace("@PLUG_INFO_RESOURCE_PATH@", ".").replace("@PLUG_INFO_ROOT@", ".")
        (out / "plugInfo.json").write_text(info)
        (out / "generatedSchema.usda").write_text((Path(tmp) / "generatedSchema.usda").read_text())
    return [out / "plugInfo.json", out / "generatedSchema.usda"]


# ---------------------------------------------------------------------- export
def _vec3d(arr):
    from pxr import Vt
    return Vt.Vec3dArray.FromNumpy(np.ascontiguousarray(np.asarray(arr, dtype=np.float64).reshape(-1, 3)))


def _vec3f(arr):
    from pxr import Vt
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(np.asarray(arr, dtype=np.float32).reshape(-1, 3)))


def _doubles(arr):
    from pxr import Vt
    return Vt.DoubleArray.FromNumpy(np.ascontiguousarray(np.asarray(arr, dtype=np.float64).ravel()))


def _canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def _attr(prim, name, type_name, value, *, uniform=False, time=None):
    from pxr import Sdf
    a = prim.GetAttribute(name)
    if not a:
        a = prim.CreateAttribute(name, type_name, False, Sdf.VariabilityUniform if uniform else
                                 Sdf.VariabilityVarying)
    if time is None:
        a.Set(value)
    else:
        a.Set(value, time)
    return a


def _preview_data(solid, lods, n_fibres):
    from ._fibres import fibre_polylines, seed_fibres
    from ._tessellate import BoundaryTessellation

    meshes = {}
    for name, res in lods.items():
        t = BoundaryTessellation(solid, res)
        meshes[name] = (t.positions, t.faces)
    seeds = seed_fibres(solid, n_fibres, seed=0)
    fibres = fibre_polylines(solid, seeds, 17)
    return meshes, fibres


def _nurbs_faces(solid):
    """Exact boundary faces as NURBS patch data (unrolled periodic knots, u fastest points)."""
    faces = []
    for f in solid.boundary_faces():
        surf = solid.boundary_surface(f)
        b1, b2 = surf.bases
        cp = surf.control_points
        idx1, idx2 = b1.function_map, b2.function_map  # extended (wrapped) control nets for periodic directions
        net = cp[np.ix_(idx1, idx2)]
        faces.append((f, b1, b2, net))
    return faces


def export_usd(muscle: Muscle, path, *, sequence: dict | None = None, lods=None, n_fibres: int = 64,
               up_axis: str = "Z", frames_per_second: float | None = None, progress=None) -> Path:
    """Write a muscle as a USD stage (``.usda`` or ``.usdc``), atomically.

    Parameters
    ----------
    sequence : dict of float to dict of str to BSplineSolid, optional
        A deformation sequence: time code -> solid id -> deformed solid. Control
        points, every preview and the extent get time samples at those times;
        the default values stay the rest pose.
    lods : dict of str to resolution, optional
        Level-of-detail variants of the preview mesh (default low/medium/high).
    frames_per_second : float, optional
        With a sequence: the stage's time codes (and frames) per second; the
        stage's start and end time codes are the sequence's first and last.
    progress : callable, optional
        Receives a message as frames are written.
    """
    from pxr import Kind, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix.lower() not in SUFFIXES["usd"]:
        raise MyosolidError(f"{path}: need a .usda, .usdc or .usd file name", code="USD_EXTENSION")
    lods = lods or {"low": (2, 24, 24), "medium": (4, 48, 64), "high": (8, 96, 128)}
    doc = to_document(muscle)
    with replacing(path, exists=False) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageMetersPerUnit(stage, 0.001 if doc["units"] == "mm" else 1.0)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up_axis == "Z" else UsdGeom.Tokens.y)
        root = UsdGeom.Xform.Define(stage, f"/{identifier(doc['muscle'].get('name'), fallback='Muscle')}")
        stage.SetDefaultPrim(root.GetPrim())
        Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
        header = {k: v for k, v in doc.items() if k not in ("solids", "nesting", "links")}
        _attr(root.GetPrim(), _NS + "document", Sdf.ValueTypeNames.String, _canonical(header), uniform=True)
        frames = sequence or {}
        times = sorted(frames.keys())
        if times:
            stage.SetStartTimeCode(float(times[0]))
            stage.SetEndTimeCode(float(times[-1]))
            if frames_per_second is not None:
                stage.SetTimeCodesPerSecond(float(frames_per_second))
                stage.SetFramesPerSecond(float(frames_per_second))
        paths = {}
        for entry, rec in zip(doc["solids"], muscle.solids.values(), strict=True):
            p = root.GetPath().AppendChild(prim_name(rec.id))
            paths[rec.id] = p
            prim = stage.DefinePrim(p, USD_PRIM_TYPE)
            _write_solid(prim, entry, rec)
            sample_params = Fit.for_solid(rec.solid).sample_parameters
            _write_previews(stage, prim, rec.solid, lods, n_fibres, None, sample_params)
            for n, t in enumerate(times):
                if progress is not None and ((n + 1) % 50 == 0 or n + 1 == len(times)):
                    progress(f"{rec.id}: wrote {n + 1}/{len(times)} time samples")
                s_t = frames[t].get(rec.id)
                if s_t is not None:
                    _attr(prim, _NS + "controlPoints", Sdf.ValueTypeNames.Point3dArray, _vec3d(s_t.control_points),
                          time=t)
                    _write_previews(stage, prim, s_t, lods, n_fibres, t, sample_params)
        for n in doc.get("nesting", []):
            child = stage.GetPrimAtPath(paths[n["child"]])
            child.AddAppliedSchema(NESTING_API)
            rel = child.CreateRelationship(_NS + "nesting:parent", False)
            rel.SetTargets([paths[n["parent"]]])
            _attr(child, _NS + "nesting:stores", Sdf.ValueTypeNames.Token, n["stores"], uniform=True)
            par = np.asarray(n["parameters"]["data"], dtype=np.float64)
            _attr(child, _NS + "nesting:parameters", Sdf.ValueTypeNames.Double3Array, _vec3d(par))
            _attr(child, _NS + "nesting:shape", Sdf.ValueTypeNames.IntArray,
                  Vt.IntArray(list(n["parameters"]["shape"])), uniform=True)
        for i, k in enumerate(doc.get("links", []), start=1):
            a = stage.GetPrimAtPath(paths[k["a"]])
            ns = f"{_NS}link:link{i}:"
            a.AddAppliedSchema(f"{LINK_API}:link{i}")
            a.CreateRelationship(ns + "b", False).SetTargets([paths[k["b"]]])
            for side in "ab":
                par = np.asarray(k[f"{side}_parameters"]["data"], dtype=np.float64)
                _attr(a, f"{ns}{side}Parameters", Sdf.ValueTypeNames.Double3Array, _vec3d(par))
        stage.GetRootLayer().pseudoRoot.SetInfo("fallbackPrimTypes", {USD_PRIM_TYPE: Vt.TokenArray(["Xform"])})
        if _state["registered"]:
            stage.WriteFallbackPrimTypes()
        stage.GetRootLayer().Save()
        del stage
    return path


def _write_solid(prim, entry, rec: SolidRecord) -> None:
    from pxr import Sdf

    s = rec.solid
    T = Sdf.ValueTypeNames
    _attr(prim, _NS + "id", T.String, rec.id, uniform=True)
    _attr(prim, _NS + "topology", T.Token, s.topology, uniform=True)
    for a, axis in enumerate("uvw"):
        b = s.bases[a]
        _attr(prim, f"{_NS}{axis}Count", T.Int, int(b.n), uniform=True)
        _attr(prim, f"{_NS}{axis}Order", T.Int, int(b.degree + 1), uniform=True)
        _attr(prim, f"{_NS}{axis}Form", T.Token, "periodic" if b.periodic else "open", uniform=True)
        _attr(prim, f"{_NS}{axis}Knots", T.DoubleArray, _doubles(b.knots))
    _attr(prim, _NS + "controlPoints", T.Point3dArray, _vec3d(s.control_points))
    _attr(prim, _NS + "sampleParameters", T.Double3Array,
          _vec3d(rec.sample_parameters if rec.sample_parameters is not None else np.zeros((0, 3))))
    _attr(prim, _NS + "samplePoints", T.Point3dArray,
          _vec3d(rec.sample_points if rec.sample_points is not None else np.zeros((0, 3))))
    _attr(prim, _NS + "fibreDirection", T.Token, "w", uniform=True)
    _attr(prim, _NS + "fibreGroup", T.Token, rec.fibre_group or "", uniform=True)
    _attr(prim, _NS + "name", T.String, rec.name or "", uniform=True)
    for key, attr in (("fit_report", "fitReport"), ("architecture_report", "architectureReport"),
                      ("extras", "extras")):
        val = entry.get(key)
        _attr(prim, _NS + attr, T.String, "" if val is None else _canonical(val), uniform=True)
    flags = {"samples": rec.sample_parameters is not None, "points": rec.sample_points is not None}
    _attr(prim, _NS + "present", T.String, _canonical(flags), uniform=True)


def _write_previews(stage, prim, solid, lods, n_fibres, time, sample_params) -> None:
    from pxr import UsdGeom, Vt

    meshes, fibres = _preview_data(solid, lods, n_fibres)
    base = prim.GetPath()
    cp = solid.control_points.reshape(-1, 3)
    size = float(np.ptp(cp, axis=0).max()) or 1.0
    lo, hi = cp.min(axis=0) - 1e-6 * size, cp.max(axis=0) + 1e-6 * size
    ext = Vt.Vec3fArray.FromNumpy(np.array([np.nextafter(lo.astype(np.float32), -np.inf),
                                            np.nextafter(hi.astype(np.float32), np.inf)], dtype=np.float32))
    UsdGeom.Boundable(prim).CreateExtentAttr().Set(ext) if time is None else \
        UsdGeom.Boundable(prim).GetExtentAttr().Set(ext, time)
    mesh = UsdGeom.Mesh.Define(stage, base.AppendChild("Preview"))
    vset = mesh.GetPrim().GetVariantSets().AddVariantSet("lod")
    for name, (pts, tri) in meshes.items():
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            _set(mesh.CreatePointsAttr(), _vec3f(pts), time)
            if time is None:
                mesh.CreateFaceVertexCountsAttr().Set(Vt.IntArray([3] * len(tri)))
                mesh.CreateFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(tri.astype(np.int32).ravel()))
                mesh.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
            _set(mesh.CreateExtentAttr(), UsdGeom.Boundable.ComputeExtentFromPlugins(mesh, 0) or
                 Vt.Vec3fArray.FromNumpy(np.array([pts.min(0), pts.max(0)], dtype=np.float32)), time)
    vset.SetVariantSelection("medium" if "medium" in meshes else next(iter(meshes)))
    curves = UsdGeom.BasisCurves.Define(stage, base.AppendChild("Fibres"))
    if time is None:
        curves.CreateTypeAttr().Set(UsdGeom.Tokens.linear)
        curves.CreateCurveVertexCountsAttr().Set(Vt.IntArray([fibres.shape[1]] * fibres.shape[0]))
        curves.CreateWidthsAttr().Set(Vt.FloatArray([0.3]))
        curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    _set(curves.CreatePointsAttr(), _vec3f(fibres), time)
    _set(curves.CreateExtentAttr(), Vt.Vec3fArray.FromNumpy(
        np.array([fibres.reshape(-1, 3).min(0), fibres.reshape(-1, 3).max(0)], dtype=np.float32)), time)
    samples = solid.evaluate(sample_params)
    points = UsdGeom.Points.Define(stage, base.AppendChild("Samples"))
    if time is None:
        points.CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
        points.CreateWidthsAttr().Set(Vt.FloatArray([0.5]))
        points.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    _set(points.CreatePointsAttr(), _vec3f(samples), time)
    _set(points.CreateExtentAttr(), Vt.Vec3fArray.FromNumpy(np.array([samples.min(0), samples.max(0)],
                                                                       dtype=np.float32)), time)
    faces = UsdGeom.Scope.Define(stage, base.AppendChild("Faces"))
    if time is None:
        faces.CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    for f, b1, b2, net in _nurbs_faces(solid):
        patch = UsdGeom.NurbsPatch.Define(stage, faces.GetPath().AppendChild(f"face_{f}"))
        pts = net.transpose(1, 0, 2).reshape(-1, 3)  # u (first face parameter) fastest
        if time is None:
            patch.CreateUVertexCountAttr().Set(int(net.shape[0]))
            patch.CreateVVertexCountAttr().Set(int(net.shape[1]))
            patch.CreateUOrderAttr().Set(int(b1.degree + 1))
            patch.CreateVOrderAttr().Set(int(b2.degree + 1))
            patch.CreateUKnotsAttr().Set(_doubles(b1.unrolled_knots))
            patch.CreateVKnotsAttr().Set(_doubles(b2.unrolled_knots))
            patch.CreateUFormAttr().Set(UsdGeom.Tokens.periodic if b1.periodic else UsdGeom.Tokens.open)
            patch.CreateVFormAttr().Set(UsdGeom.Tokens.periodic if b2.periodic else UsdGeom.Tokens.open)
            patch.CreateURangeAttr().Set((0.0, 1.0))
            patch.CreateVRangeAttr().Set((0.0, 1.0))
            patch.CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
        _set(patch.CreatePointsAttr(), _vec3f(pts), time)
        _set(patch.CreateExtentAttr(), Vt.Vec3fArray.FromNumpy(np.array([pts.min(0), pts.max(0)], dtype=np.float32)),
             time)


def _set(attr, value, time):
    if time is None:
        attr.Set(value)
    else:
        attr.Set(value, time)


# ---------------------------------------------------------------------- import
_ARC_LISTS = (("references", "referenceList"), ("payloads", "payloadList"), ("inherits", "inheritPathList"),
              ("specializes", "specializesList"))
_CLIP_KEYS = ("clips", "clipSets")
USD_LIMITS = {"bytes": 256 * 1024 * 1024, "depth": 64, "array_items": 50_000_000 // 3, "knots": 100_000,
              "specs": 50_000, "prims": 10_000}


def _asset_values(value):
    """Every Sdf.AssetPath inside a metadata value (dictionaries and lists walked without recursion)."""
    from pxr import Sdf

    out, stack = [], [value]
    while stack:
        v = stack.pop()
        if isinstance(v, Sdf.AssetPath):
            out.append(v)
        elif isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, (list, tuple)):
            stack.extend(v)
        elif type(v).__name__ == "AssetPathArray":    # numeric arrays hold no asset paths: never walked
            out.extend(v)
    return out


class _TooMany(Exception):
    pass


def _untrusted_check(layer, folder: Path) -> None:
    """The trust boundary of a muscle file, on the layer alone, before any stage is composed.

    Every spec of the layer is walked (the layer itself, prims, variant sets and variants, attributes and
    relationships): composition arcs (sublayers, references, payloads, inherits, specializes, in prims or in
    variants) and value clips are refused (``USD_COMPOSITION_REFUSED``); an asset path anywhere (attribute
    values, time samples, any metadata such as ``customData``) must stay inside the document's folder
    (``USD_ASSET_OUTSIDE``).
    """
    from pxr import Sdf

    if layer.subLayerPaths:
        raise MyosolidError(f"{layer.identifier}: sublayers are not accepted in a muscle file "
                            f"({list(layer.subLayerPaths)})", code="USD_COMPOSITION_REFUSED")
    arcs, outside = [], []
    root = folder.resolve()

    def check_assets(where, value):
        for a in _asset_values(value):
            if not a.path:
                continue
            # by name only: an outside path is refused without touching the file system there
            target = os.path.normpath(os.path.join(str(root), a.path))
            if target != str(root) and not target.startswith(str(root) + os.sep):
                outside.append(f"{where} points outside the folder ({a.path})")

    def check_metadata(where, spec):
        for key in spec.ListInfoKeys():
            if key in _CLIP_KEYS:
                arcs.append(f"{where} has value clips ({key})")
                continue
            check_assets(f"{where} ({key})", spec.GetInfo(key))

    check_metadata("the layer", layer.pseudoRoot)

    count = [0]

    def visit(path):
        count[0] += 1
        if count[0] > USD_LIMITS["specs"]:
            raise _TooMany()
        spec = layer.GetObjectAtPath(path)
        prim = spec.primSpec if isinstance(spec, Sdf.VariantSpec) else spec
        if isinstance(prim, Sdf.PrimSpec):
            for kind, attr in _ARC_LISTS:
                if getattr(prim, attr).GetAddedOrExplicitItems():
                    arcs.append(f"{path} has {kind}")
        if isinstance(spec, (Sdf.PrimSpec, Sdf.PropertySpec, Sdf.VariantSetSpec, Sdf.VariantSpec)):
            target = prim if isinstance(spec, Sdf.VariantSpec) else spec
            check_metadata(str(path), target)
        if isinstance(spec, Sdf.AttributeSpec):
            value = spec.default
            n = len(value) if hasattr(value, "__len__") and not isinstance(value, str) else 0
            limit = USD_LIMITS["knots"] if str(path).endswith("Knots") else USD_LIMITS["array_items"]
            if n > limit:   # refused before any check or conversion walks it
                raise MyosolidError(f"{path}: {n} values; the limit is {limit}", code="ARRAY_TOO_LARGE")
            check_assets(str(path), value)
            for t in layer.ListTimeSamplesForPath(path):
                check_assets(f"{path} at time {t}", layer.QueryTimeSample(path, t))

    try:
        layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    except _TooMany:
        raise MyosolidError(f"{layer.identifier}: more than {USD_LIMITS['specs']} prims and properties",
                            code="DOCUMENT_TOO_LARGE") from None
    if arcs:
        raise MyosolidError("; ".join(arcs[:5]), code="USD_COMPOSITION_REFUSED")
    if outside:
        raise MyosolidError("; ".join(outside[:5]), code="USD_ASSET_OUTSIDE")


def _text_depth(data: bytes) -> int:
    """Deepest nesting of braces, brackets and parentheses of a .usda text outside double-quoted strings."""
    from ._validate import max_depth
    table = bytes.maketrans(b"()", b"[]")   # one scanner: parentheses count like brackets
    return max_depth(data.translate(table), USD_LIMITS["depth"])


def _precheck(path: Path) -> None:
    """Limits before pxr parses a byte: size, and for text layers the nesting depth (deep nests crash the
    text parser)."""
    size = path.stat().st_size
    if size > USD_LIMITS["bytes"]:
        raise MyosolidError(f"{path}: {size} bytes; the limit is {USD_LIMITS['bytes']}", code="DOCUMENT_TOO_LARGE")
    with open(path, "rb") as fh:
        head = fh.read(8)
        if head.startswith(b"#usda"):
            text = head + fh.read()
            depth = _text_depth(text)
            if depth > USD_LIMITS["depth"]:
                raise MyosolidError(f"{path}: prims, dictionaries and lists nest {depth} deep; the limit is "
                                    f"{USD_LIMITS['depth']}", code="DOCUMENT_TOO_DEEP")
            prims = sum(text.count(k) for k in (b"def ", b"over ", b"class "))
            if prims > USD_LIMITS["prims"]:
                raise MyosolidError(f"{path}: about {prims} prims; the limit is {USD_LIMITS['prims']}",
                                    code="DOCUMENT_TOO_LARGE")


def _issue(code: str, message: str):
    from ._validate import SPEC, Issue
    c = CODES[code]
    return Issue(code, c.severity, "", message, {}, 1, f"{SPEC}#{c.anchor}")


def _embedded_json(text, where: str):
    """JSON held in a string attribute, read by the document parser (duplicate keys, NaN, limits refused)."""
    from ._validate import Collector, parse_bytes

    if not isinstance(text, str):
        raise MyosolidError(f"{where}: not a string", code="USD_NOT_MYOSOLID")
    col = Collector()
    data = parse_bytes(text.encode("utf-8", "surrogatepass"), col)
    if data is None:
        first = next(iter(col.items.values()))
        raise MyosolidError(f"{where}: {first.message}", code=first.code)
    return data


def stage_to_document(stage, time: float | None = None) -> dict:
    """The format-1.0 document held by a stage written by :func:`export_usd`: the rest pose (the attributes'
    default values), or with ``time`` the control points at that time code (a deformation sequence)."""
    try:
        return _stage_to_document(stage, time)
    except MyosolidError:
        raise
    except (TypeError, ValueError, AttributeError, IndexError, KeyError) as exc:  # a stage not written by us
        raise MyosolidError(f"the stage's muscle prims are malformed ({type(exc).__name__}: {exc})",
                            code="USD_NOT_MYOSOLID") from None


def _stage_to_document(stage, time: float | None = None) -> dict:
    from pxr import Usd

    at = Usd.TimeCode.Default() if time is None else Usd.TimeCode(float(time))
    root = stage.GetDefaultPrim()
    if not root or not root.GetAttribute(_NS + "document"):
        raise MyosolidError("the stage holds no Myosolid muscle (no default prim with myosolid:document)",
                            code="USD_NOT_MYOSOLID")
    doc = _embedded_json(root.GetAttribute(_NS + "document").Get(), f"{root.GetPath()}.myosolid:document")
    solids, nesting, links = [], [], {}
    for prim in root.GetChildren():
        if prim.GetTypeName() != USD_PRIM_TYPE:
            continue
        g = prim.GetAttribute
        present = _embedded_json(g(_NS + "present").Get() or "{}", f"{prim.GetPath()}.myosolid:present")
        n = [int(g(f"{_NS}{a}Count").Get()) for a in "uvw"]
        entry = {"id": g(_NS + "id").Get()}
        if g(_NS + "name").Get():
            entry["name"] = g(_NS + "name").Get()
        entry["topology"] = str(g(_NS + "topology").Get())
        entry["degree"] = [int(g(f"{_NS}{a}Order").Get()) - 1 for a in "uvw"]
        entry["periodic"] = [str(g(f"{_NS}{a}Form").Get()) == "periodic" for a in "uvw"]
        entry["knots"] = {a: np.asarray(g(f"{_NS}{a}Knots").Get(), dtype=np.float64).tolist() for a in "uvw"}
        cp = np.asarray(g(_NS + "controlPoints").Get(at), dtype=np.float64)
        entry["control_points"] = {"shape": [*n, 3], "data": cp.ravel().tolist()}
        if present.get("samples"):
            sp = np.asarray(g(_NS + "sampleParameters").Get(), dtype=np.float64)
            entry["samples"] = {"parameters": {"shape": [len(sp), 3], "data": sp.ravel().tolist()}}
            if present.get("points"):
                pp = np.asarray(g(_NS + "samplePoints").Get(), dtype=np.float64)
                entry["samples"]["points"] = {"shape": [len(pp), 3], "data": pp.ravel().tolist()}
        entry["fibres"] = {"direction": "w"}
        if g(_NS + "fibreGroup").Get():
            entry["fibres"]["group"] = str(g(_NS + "fibreGroup").Get())
        for key, attr in (("fit_report", "fitReport"), ("architecture_report", "architectureReport"),
                          ("extras", "extras")):
            text = g(_NS + attr).Get()
            if text:
                entry[key] = _embedded_json(text, f"{prim.GetPath()}.myosolid:{attr}")
        solids.append(canonical_order(entry, "solid"))
        if NESTING_API in _applied(prim):
            targets = prim.GetRelationship(_NS + "nesting:parent").GetTargets()
            parent = stage.GetPrimAtPath(targets[0]) if targets else None
            par = np.asarray(g(_NS + "nesting:parameters").Get(), dtype=np.float64)
            shape = list(g(_NS + "nesting:shape").Get() or [len(par), 3])
            nesting.append({"child": entry["id"],
                            "parent": parent.GetAttribute(_NS + "id").Get() if parent else "",
                            "stores": str(g(_NS + "nesting:stores").Get()),
                            "parameters": {"shape": shape, "data": par.ravel().tolist()}})
        for n, link in _links_of(prim):
            links[n] = {"a": entry["id"], **link}
    out = dict(doc)
    out["solids"] = solids
    if nesting:
        out["nesting"] = nesting
    bad = next((m for _, check, m in _link_problems(stage) if check == "LINK_MALFORMED"), None)
    if bad is not None:    # what a reader cannot take as links without losing one
        raise MyosolidError(f"its links are malformed: {bad}", code="USD_NOT_MYOSOLID")
    if links:
        if "links" in doc:
            raise MyosolidError(f"{root.GetPath()}: links both in myosolid:document and as {LINK_API}",
                                code="USD_NOT_MYOSOLID")
        out["links"] = [links[n] for n in sorted(links)]
    return canonical_order(out)


def _applied(prim) -> list[str]:
    """The API schemas applied to a prim as its layer says (``apiSchemas``), whether or not the plugin is
    registered (USD leaves schemas it does not know out of ``GetAppliedSchemas``)."""
    op = prim.GetMetadata("apiSchemas")
    return [str(x) for x in op.ApplyOperations([])] if op else []


def _link_instances(prim) -> list[tuple[int, str]]:
    """``(N, "link<N>")`` of each well-named ``MyosolidLinkAPI:link<N>`` applied to a prim."""
    out = []
    for s in _applied(prim):
        inst = s[len(LINK_API) + 1:] if s.startswith(LINK_API + ":") else ""
        digits = inst[4:]
        if inst.startswith("link") and digits.isascii() and digits.isdigit() and digits[0] != "0" and len(digits) <= 9:
            out.append((int(digits), inst))
    return out


def _link_target(prim, inst: str):
    """``(the solid prim that link instance ``inst``'s b names, or None, its targets)``: one relationship
    target, a Myosolid solid among the muscle's solids (a child of the default prim)."""
    from pxr import Usd

    rel = prim.GetProperty(f"{_NS}link:{inst}:b")
    try:   # authored as something else than the relationship the schema declares: USD raises
        targets = list(rel.GetTargets()) if isinstance(rel, Usd.Relationship) else []
    except Exception:
        targets = []
    b = prim.GetStage().GetPrimAtPath(targets[0]) if len(targets) == 1 else None
    ok = (b and b.GetTypeName() == USD_PRIM_TYPE and b.GetParent() == prim.GetStage().GetDefaultPrim())
    return (b if ok else None), targets


def _link_problems(stage):
    """Every way the muscle's links (under the default prim) go wrong, as ``(prim, check, message)``:
    ``LINK_MALFORMED`` (an instance not named link<N>, on a prim that is not one of the muscle's solids, N
    used twice or not 1 ... L, link properties without their applied instance, a parameter array that is
    not double3[], b not a relationship) and ``LINK_TARGET_MISSING`` (b not one of the muscle's solids)."""
    from pxr import Sdf, Usd

    root = stage.GetDefaultPrim()
    layer = stage.GetRootLayer()   # properties as authored (the registered schema would show its own types)
    seen: dict[int, str] = {}
    for prim in Usd.PrimRange(root):    # the muscle's prims, as its solids and nesting are read
        applied = [x for x in _applied(prim) if x == LINK_API or x.startswith(LINK_API + ":")]
        props = [p for p in prim.GetPropertyNames() if p.startswith(f"{_NS}link:")]
        if not applied and not props:
            continue
        where = str(prim.GetPath())
        if prim.GetTypeName() != USD_PRIM_TYPE or prim.GetParent() != root:
            yield prim, "LINK_MALFORMED", (f"{where}: link schemas or properties ({', '.join(applied + props)}) "
                                           "on a prim that is not one of the muscle's solids")
            continue
        good = _link_instances(prim)
        names = {i for _, i in good}
        for x in applied:
            if x[len(LINK_API) + 1:] not in names:
                yield prim, "LINK_MALFORMED", f"{where}: {x}: the instance name must be link<N>, N = 1, 2, ..."
        for p in props:
            inst, _, leaf = p[len(f"{_NS}link:"):].partition(":")
            if inst not in names or leaf not in ("b", "aParameters", "bParameters"):
                yield prim, "LINK_MALFORMED", f"{where}.{p}: no applied {LINK_API}:{inst} has this property"
        for n, inst in good:
            if n in seen:
                yield prim, "LINK_MALFORMED", f"{where}: {LINK_API}:{inst} is also applied to {seen[n]}"
            seen.setdefault(n, where)
            for side in "ab":
                name = f"{_NS}link:{inst}:{side}Parameters"
                spec = layer.GetPropertyAtPath(prim.GetPath().AppendProperty(name))
                if spec is not None and (not isinstance(spec, Sdf.AttributeSpec) or str(spec.typeName) != "double3[]"):
                    got = spec.typeName if isinstance(spec, Sdf.AttributeSpec) else "a relationship"
                    yield prim, "LINK_MALFORMED", f"{where}.{name}: need double3[], got {got}"
            spec = layer.GetPropertyAtPath(prim.GetPath().AppendProperty(f"{_NS}link:{inst}:b"))
            if spec is not None and not isinstance(spec, Sdf.RelationshipSpec):
                yield prim, "LINK_MALFORMED", f"{where}.{_NS}link:{inst}:b: need a relationship, got an attribute"
                continue
            b, targets = _link_target(prim, inst)
            if b is None:
                yield (prim, "LINK_TARGET_MISSING", f"{where}: {_NS}link:{inst}:b targets "
                       f"{[str(t) for t in targets]}, not one of the muscle's solids")
    if seen and sorted(seen) != list(range(1, len(seen) + 1)):
        got = sorted(seen)
        shown = ", ".join(f"link{n}" for n in got[:10]) + (f" and {len(got) - 10} more" if len(got) > 10 else "")
        yield root, "LINK_MALFORMED", f"the link instances are {shown}; need link1 ... link{len(got)}, each once"


def _links_of(prim):
    """The links whose solid a is this prim: ``(N, {"b", "a_parameters", "b_parameters"})`` per instance."""
    for n, inst in _link_instances(prim):
        ns = f"{_NS}link:{inst}:"
        b, _ = _link_target(prim, inst)   # none: "" (myosolid:LinkTarget reports it, as for nesting)
        link = {"b": b.GetAttribute(_NS + "id").Get() if b is not None else ""}
        for side in "ab":
            attr = prim.GetAttribute(f"{ns}{side}Parameters")
            par = np.asarray((attr.Get() if attr else None) or [], dtype=np.float64).reshape(-1, 3)
            link[f"{side}_parameters"] = {"shape": [len(par), 3], "data": par.ravel().tolist()}
        yield n, link


def _open_checked(path):
    from pxr import Sdf, Usd

    p = Path(path)
    try:
        _precheck(p)
    except OSError as exc:
        raise MyosolidError(f"{path}: {exc.strerror or exc}", code="USD_UNREADABLE") from None
    try:
        layer = Sdf.Layer.FindOrOpen(str(p))
    except Exception as exc:  # pxr raises Tf.ErrorException for a malformed layer
        raise MyosolidError(f"{path}: not a USD file this reader can open ({str(exc).strip().splitlines()[-1]})",
                            code="USD_UNREADABLE") from None
    if layer is None:
        raise MyosolidError(f"{path}: not a USD file this reader can open", code="USD_UNREADABLE")
    _untrusted_check(layer, p.parent)
    # composed without a session layer's opinions and without loading payloads; then a second line of
    # defence: the stage may use no layer but the file itself
    stage = Usd.Stage.Open(layer, Usd.Stage.LoadNone)
    others = [x.identifier for x in stage.GetUsedLayers() if x != layer and not x.anonymous]
    if others:
        raise MyosolidError(f"{path}: composing it would open {others[:3]}", code="USD_COMPOSITION_REFUSED")
    return stage


def time_samples(path) -> list[float]:
    """The time codes at which a stage written by :func:`export_usd` holds deformed control points (empty for a
    stage with the rest pose only)."""
    stage = _open_checked(path)
    times: set[float] = set()
    root = stage.GetDefaultPrim()
    for prim in (root.GetChildren() if root else []):
        attr = prim.GetAttribute(_NS + "controlPoints")
        if attr:
            times.update(attr.GetTimeSamples())
    return sorted(times)


def import_usd(path, *, strict: bool = False, time: float | None = None) -> Muscle:
    """Read a muscle from a USD file written by :func:`export_usd`, validated like a JSON document.

    ``time`` reads the pose at that time code of a deformation sequence (:func:`time_samples` lists them;
    ``myosolid animate`` writes one per frame) instead of the rest pose; it is validated the same way.

    Raises
    ------
    DocumentError
        Like :func:`myosolid.load`: its ``report`` lists every issue (codes as :func:`validate_usd` gives
        them, without USD's own validators).
    """
    if time is not None and not np.isfinite(time):
        raise ParameterError(f"time: got {time}; need a finite time code")
    report, migrated = _validate_usd(path, strict=strict, max_issues=10_000, usd_validators=False, time=time)
    if migrated is None:
        raise document_error(path, report, strict)
    return build_muscle(migrated)


# ------------------------------------------------------------------ validation
_VALIDATORS = ("myosolid:KnotCounts", "myosolid:LatticeSize", "myosolid:NestingTarget", "myosolid:CollapsedAxis",
               "myosolid:LinkTarget")
_CHECKS = ("KNOT_COUNT", "LATTICE_SHAPE", "AXIS_NOT_COLLAPSED", "NESTING_TARGET_MISSING", "LINK_TARGET_MISSING",
           "LINK_MALFORMED")


def _register_validators() -> None:
    """Project validators, registered with UsdValidation from Python (run with the built-in ones)."""
    from pxr import UsdValidation

    reg = UsdValidation.ValidationRegistry()

    def make(name, check):
        md = UsdValidation.ValidatorMetadata(name=name, doc=check.__doc__ or name, keywords=["myosolid"],
                                             schemaTypes=[], isTimeDependent=False, isSuite=False)

        def task(stage, *args):
            errors = []
            for prim, code, msg in check(stage):
                site = UsdValidation.ValidationErrorSite(stage, prim.GetPath())
                errors.append(UsdValidation.ValidationError(code, UsdValidation.ValidationErrorType.Error, [site],
                                                            msg))
            return errors
        if not reg.HasValidator(name):
            reg.RegisterStageValidator(md, task)

    for name, check in zip(_VALIDATORS, (_check_knots, _check_lattice, _check_nesting, _check_axis, _link_problems),
                           strict=True):
        make(name, check)


def _solid_prims(stage):
    return [p for p in stage.Traverse() if p.GetTypeName() == USD_PRIM_TYPE]


def _check_knots(stage):
    """Knot counts: n + degree + 1 (open) or n + 1 (periodic) per direction."""
    for prim in _solid_prims(stage):
        for a in "uvw":
            n = prim.GetAttribute(f"{_NS}{a}Count").Get()
            order = prim.GetAttribute(f"{_NS}{a}Order").Get()
            per = prim.GetAttribute(f"{_NS}{a}Form").Get() == "periodic"
            knots = prim.GetAttribute(f"{_NS}{a}Knots").Get() or []
            need = n + 1 if per else n + order
            if len(knots) != need:
                yield (prim, "KNOT_COUNT",
                       f"knots in {a}: got {len(knots)} for {n} control points of order {order}; need {need}")


def _check_lattice(stage):
    """Lattice size: uCount * vCount * wCount control points."""
    for prim in _solid_prims(stage):
        n = [prim.GetAttribute(f"{_NS}{a}Count").Get() for a in "uvw"]
        got = len(prim.GetAttribute(_NS + "controlPoints").Get() or [])
        if got != n[0] * n[1] * n[2]:
            yield prim, "LATTICE_SHAPE", f"{got} control points for a {n[0]}x{n[1]}x{n[2]} lattice"


def _check_nesting(stage):
    """Nesting targets: the parent relationship names one Myosolid solid."""
    for prim in _solid_prims(stage):
        if NESTING_API not in _applied(prim):
            continue
        targets = prim.GetRelationship(_NS + "nesting:parent").GetTargets()
        parent = stage.GetPrimAtPath(targets[0]) if len(targets) == 1 else None
        if not parent or parent.GetTypeName() != USD_PRIM_TYPE:
            yield prim, "NESTING_TARGET_MISSING", f"the nesting parent {list(targets)} is not a Myosolid solid"


def _check_axis(stage):
    """Collapsed axis: a cylinder's u = 0 layer is one point per w index."""
    for prim in _solid_prims(stage):
        if prim.GetAttribute(_NS + "topology").Get() != "cylinder":
            continue
        n = [prim.GetAttribute(f"{_NS}{a}Count").Get() for a in "uvw"]
        cp = np.asarray(prim.GetAttribute(_NS + "controlPoints").Get() or [], dtype=np.float64)
        if cp.size == 0 or cp.size != 3 * n[0] * n[1] * n[2]:
            continue
        cp = cp.reshape(*n, 3)
        spread, scale = axis_spread(cp)
        if spread.max() > DEFAULT_TOLERANCES.collapse * scale:
            yield prim, "AXIS_NOT_COLLAPSED", "the u = 0 layer is not one point per w index"


def validate_usd(path, *, strict: bool = False, max_issues: int = 100, return_document: bool = False):
    """Validate a USD muscle file: built-in UsdValidation validators, the project's, then the document checks.

    Returns a :class:`Report` with the same codes and format as for JSON documents;
    pointers are prim paths (and, for the document checks, the JSON Pointer of
    the converted document after a ``#``).
    """
    report, doc = _validate_usd(path, strict=strict, max_issues=max_issues)
    return (report, doc) if return_document else report


def _validate_usd(path, *, strict: bool = False, max_issues: int = 100, usd_validators: bool = True,
                  time: float | None = None):
    """``(report, migrated document or None)``; ``usd_validators`` False skips USD's own validators (import)."""
    from ._validate import Collector, finish_report, validate_document

    col = Collector()
    if usd_validators:
        try:
            register()
        except MyosolidError as exc:
            col.add("USD_VALIDATOR", "", validator="register", message=str(exc))
    try:
        stage = _open_checked(path)
    except MyosolidError as exc:
        if exc.code in ("DOCUMENT_TOO_LARGE", "DOCUMENT_TOO_DEEP", "ARRAY_TOO_LARGE"):
            col.add("USD_UNREADABLE", "", reason=f"[{exc.code}] {exc.args[0]}")
            return finish_report(col, str(path), None, strict, max_issues), None
        code = exc.code if exc.code in ("USD_COMPOSITION_REFUSED", "USD_ASSET_OUTSIDE") else "USD_UNREADABLE"
        col.add(code, "", reason=exc.args[0])
        return finish_report(col, str(path), None, strict, max_issues), None
    from pxr import UsdValidation

    reg = UsdValidation.ValidationRegistry()
    for v in (reg.GetOrLoadAllValidators() if usd_validators else []):
        name = v.GetMetadata().name
        try:   # a context runs a validator of any kind (stage, prim, schema type) over the whole stage
            errors = UsdValidation.ValidationContext([v]).Validate(stage)
        except Exception as exc:  # pragma: no cover - a validator that cannot run on this stage
            col.add("USD_VALIDATOR", "", validator=name, message=f"could not run: {exc}")
            continue
        for e in errors or []:
            if e.HasNoError():
                continue
            sites = e.GetSites()
            where = ""
            if sites and sites[0].IsProperty():
                where = str(sites[0].GetProperty().GetPath())
            elif sites and sites[0].IsPrim():
                where = str(sites[0].GetPrim().GetPath())
            ident = str(e.GetName())
            if name.startswith("myosolid:") and ident in _CHECKS:
                col.add("USD_SCHEMA_CHECK", where, validator=name, check=ident, message=e.GetMessage())
            elif e.GetType() == UsdValidation.ValidationErrorType.Error:
                col.add("USD_VALIDATOR", where, validator=name, message=e.GetMessage())
            else:
                col.add("USD_VALIDATOR_WARNING", where, validator=name, message=e.GetMessage())
    try:
        doc = stage_to_document(stage, time)
    except MyosolidError as exc:
        if exc.code in CODES and CODES[exc.code].phase == "read":   # the embedded JSON: its own code
            col.items[(exc.code, "", exc.args[0])] = _issue(exc.code, exc.args[0])
        else:
            col.add("USD_NOT_MYOSOLID", "", reason=exc.args[0])
        return finish_report(col, str(path), None, strict, max_issues), None
    except Exception as exc:
        col.add("USD_NOT_MYOSOLID", "", reason=f"{type(exc).__name__}: {exc}")
        return finish_report(col, str(path), None, strict, max_issues), None
    migrated = None
    if not any(i.code == "USD_SCHEMA_CHECK" for i in col.items.values()):
        sub, migrated = validate_document(doc, path=str(path), strict=strict, max_issues=10_000,
                                          return_document=True)
        root = str(stage.GetDefaultPrim().GetPath())
        for i in sub.issues:
            c = col.items.setdefault((i.code, f"{root}#{i.pointer}", i.message), i)
            c.pointer = f"{root}#{i.pointer}"
    report = finish_report(col, str(path), doc.get("format_version"), strict, max_issues)
    return report, (migrated if report.valid else None)
