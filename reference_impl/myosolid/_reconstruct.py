"""Reconstruction: from a closed surface mesh to a fitted solid, a document and a fit report.

data (mesh) -> contours (``_contours``) -> CVSF (``_cvsf``) -> fit (``_fit``) -> solid,
with the report measuring the solid against its source: sample residual,
two-sided surface distance, volume, cross-section areas at planes between the
contours (never used in fitting), the det J certificate, and sizes.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ._contours import ContourStack, loop_area, loops_at, read_mesh, slice_mesh
from ._cvsf import ContourCVSF
from ._document import Muscle, SolidRecord
from ._errors import ParameterError, ReconstructionError
from ._fit import Fit, fit_solid
from ._frames import frame_direction
from ._solid import BSplineSolid, sample_residual
from ._tessellate import BoundaryTessellation
from ._version import __version__

__all__ = ["reconstruct_mesh", "fit_report", "fit_contour_sets", "Reconstruction", "closest_points", "DEFAULT_SHAPE_V",
           "DEFAULT_DEGREE"]

DEFAULT_SHAPE_V = 24
DEFAULT_DEGREE = (2, 3, 3)


# ------------------------------------------------------------------ distances
def _closest_on_triangles(p, a, b, c):
    """Closest points on triangles (a, b, c) to points p, all (N, 3) (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v = vb * denom
        w = vc * denom
        out = a + ab * v[:, None] + ac * w[:, None]
        # edge regions
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out[m] = a[m] + ab[m] * t_ab[m, None]
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out[m] = a[m] + ac[m] * t_ac[m, None]
    m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    out[m] = b[m] + (c - b)[m] * t_bc[m, None]
    # vertex regions
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    return out


def closest_points(mesh, points: np.ndarray, *, candidates: int = 24):
    """Exact closest points on a triangle mesh for query points near it.

    Candidate triangles are the ``candidates`` nearest by centroid (a KD-tree);
    the exact point-triangle distance is taken over them, and a point whose
    best candidate is farther than the farthest candidate centroid's reach is
    re-checked against more triangles, so the result is exact, not sampled.
    Returns ``(closest, distance)``.
    """
    tris = np.asarray(mesh.triangles)
    cen = tris.mean(axis=1)
    radius = np.linalg.norm(tris - cen[:, None], axis=2).max()
    tree = cKDTree(cen)
    k = min(candidates, len(cen))
    best_d = np.full(len(points), np.inf)
    best_p = np.empty_like(points)
    todo = np.arange(len(points))
    pairs = 1 << 20   # point-triangle pairs held at once: memory stays bounded however far the points are
    while todo.size:
        safe = np.zeros(len(todo), dtype=bool)
        step = max(1, pairs // k)
        for s0 in range(0, len(todo), step):
            part = todo[s0:s0 + step]
            dist, idx = tree.query(points[part], k=k)
            idx = np.asarray(idx).reshape(len(part), -1)
            dist = np.asarray(dist).reshape(len(part), -1)
            p = np.repeat(points[part], idx.shape[1], axis=0)
            t = tris[idx.ravel()]
            q = _closest_on_triangles(p, t[:, 0], t[:, 1], t[:, 2]).reshape(len(part), idx.shape[1], 3)
            d = np.linalg.norm(q - points[part][:, None], axis=2)
            j = np.argmin(d, axis=1)
            better = d[np.arange(len(part)), j] < best_d[part]
            best_d[part[better]] = d[np.arange(len(part)), j][better]
            best_p[part[better]] = q[np.arange(len(part)), j][better]
            # A triangle beyond the k-th centroid is at least (dist_k - radius) away: done if that exceeds the best.
            safe[s0:s0 + step] = dist[:, -1] - radius >= best_d[part]
        if k >= len(cen):
            break
        todo = todo[~safe]
        k = min(4 * k, len(cen))
    return best_p, best_d


def _sample_mesh(mesh, n: int, seed: int) -> np.ndarray:
    import trimesh
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts)


def _sample_solid_surface(tess: BoundaryTessellation, solid: BSplineSolid, n: int, seed: int):
    """Points uniformly by area on the solid's exact boundary (triangles by area, then exact evaluation)."""
    rng = np.random.default_rng(seed)
    v, f = tess.positions, tess.faces
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], -1)
    par = tess.params[f[pick]]                       # (n, 3, 3)
    # the periodic seam: unwrap v within each triangle before interpolating
    vv = par[:, :, 1]
    wrap = (vv.max(axis=1) - vv.min(axis=1)) > 0.5
    vv[wrap] = np.where(vv[wrap] < 0.5, vv[wrap] + 1.0, vv[wrap])
    uvw = np.einsum("nk,nkd->nd", bary, par)
    uvw[:, 1] %= 1.0
    return solid.evaluate(uvw), uvw


def _stats(d: np.ndarray) -> dict:
    return {"mean_mm": float(d.mean()), "p95_mm": float(np.percentile(d, 95)), "max_mm": float(d.max())}


def fit_report(solid: BSplineSolid, mesh, *, stack: ContourStack, samples: np.ndarray, fit: Fit,
               n_surface: int = 20000, seed: int = 0, source_bytes: int | None = None,
               certificate=None) -> dict:
    """Measure a fitted solid against its source mesh (see the module notes)."""
    out: dict = {}
    out["sample_residual_mm"], out["sample_residual_relative"] = sample_residual(solid, fit.sample_parameters,
                                                                                  samples)
    nv = solid.shape[1]
    tess = BoundaryTessellation(solid, (4, 8 * nv, 8 * (solid.shape[2] - solid.degree[2])))
    sp, suvw = _sample_solid_surface(tess, solid, n_surface, seed)
    mp = _sample_mesh(mesh, n_surface, seed + 1)
    _, d_solid_to_mesh = closest_points(mesh, sp)
    bmesh = tess.mesh()
    _, d_mesh_to_solid = closest_points(bmesh, mp)
    both = np.concatenate([d_solid_to_mesh, d_mesh_to_solid])
    worst = int(np.argmax(both))
    where = sp[worst] if worst < n_surface else mp[worst - n_surface]
    out["surface_distance"] = {
        "method": f"{n_surface} points uniform by area on each surface; exact closest points on the other "
                  "(the solid's side on a tessellation finer than 1/8 of a knot span)",
        "solid_to_mesh": _stats(d_solid_to_mesh), "mesh_to_solid": _stats(d_mesh_to_solid),
        "both": _stats(both),
        "max_at": {"point_mm": [float(x) for x in where],
                   "from": "solid" if worst < n_surface else "mesh",
                   "height_mm": float(where[stack.axis])}}
    vol = solid.volume()
    out["volume"] = {"solid_mm3": vol, "mesh_mm3": float(mesh.volume),
                     "relative_error": float(vol / mesh.volume - 1.0)}
    # cross-sections midway between the contours used (never fitted)
    mids = 0.5 * (stack.heights[1:] + stack.heights[:-1])
    v, e, fe = np.asarray(mesh.vertices), np.asarray(mesh.edges_unique), np.asarray(mesh.faces_unique_edges)
    bv, be, bfe = np.asarray(bmesh.vertices), np.asarray(bmesh.edges_unique), np.asarray(bmesh.faces_unique_edges)
    rows = []
    for h in mids:
        la = sum(abs(loop_area(lp, stack.axis)) for lp in loops_at(v, e, fe, stack.axis, float(h)))
        lb = sum(abs(loop_area(lp, stack.axis)) for lp in loops_at(bv, be, bfe, stack.axis, float(h)))
        if la > 0:
            rows.append((float(h), la, lb, lb / la - 1.0))
    errs = np.abs([r[3] for r in rows])
    out["mid_plane_areas"] = {
        "planes": len(rows), "median_relative_error": float(np.median(errs)), "max_relative_error": float(errs.max()),
        "worst_height_mm": rows[int(np.argmax(errs))][0],
        "table": [{"height_mm": h, "mesh_mm2": a, "solid_mm2": b, "relative_error": r} for h, a, b, r in rows]}
    cert = certificate or solid.jacobian_certificate()
    out["jacobian"] = {"status": cert.status, "lower_bound": cert.lower_bound, "min_sampled": cert.min_sampled,
                       "where": list(cert.where), "subdivisions": cert.refinements}
    out["size"] = {"control_points": solid.n_control_points, "mesh_vertices": int(len(mesh.vertices)),
                   "mesh_triangles": int(len(mesh.faces))}
    if source_bytes is not None:
        out["size"]["source_bytes"] = int(source_bytes)
    out["contours"] = {"count": len(stack.contours), "heights_mm": [float(h) for h in stack.heights],
                       "multi_loop_events": stack.events}
    return out


def default_shape(cvsf: ContourCVSF) -> tuple[int, int, int]:
    """The default lattice: 24 around; along w one more than the contours; 4 radial layers, or 5 (and one
    fewer along w) where the harmonic radial map (crescent sections) bends the radial lines."""
    k = cvsf.n_contours
    return (4, DEFAULT_SHAPE_V, k + 1) if cvsf.radial == "linear" else (5, DEFAULT_SHAPE_V, k)


@dataclass
class Reconstruction:
    """What :func:`reconstruct_mesh` made: the solid, its fit, CVSF, contours and report."""

    solid: BSplineSolid
    fit: Fit
    samples: np.ndarray
    cvsf: ContourCVSF
    stack: ContourStack
    report: dict
    mesh: object
    origin: str | None = None  # "proximal" or "distal" where the frame decided w = 0

    def record(self, solid_id: str = "whole", fibre_group: str | None = "whole") -> SolidRecord:
        return SolidRecord(solid_id, self.solid, name="whole muscle", fibre_group=fibre_group,
                           sample_parameters=self.fit.sample_parameters, sample_points=self.samples,
                           fit_report=self.report)


ORIGIN_CHOICES = ("auto", "proximal", "distal", "low", "high")


def origin_end(origin: str, frame: dict | None, axis: str) -> tuple[str, str, str | None]:
    """Which end of the slice axis is the origin (w = 0): ``("low" | "high", how it was decided, anatomical)``.

    ``anatomical`` is ``"proximal"`` or ``"distal"`` where the frame tells, else None.

    ``proximal`` and ``distal`` need a frame that says which way the slice axis
    points (superior or inferior); ``low`` and ``high`` name the end directly;
    ``auto`` is ``proximal`` with such a frame and ``low`` without one.
    """
    if origin not in ORIGIN_CHOICES:
        raise ParameterError(f"origin: got {origin!r}; need one of {', '.join(ORIGIN_CHOICES)}")
    if origin in ("low", "high"):
        return origin, f"given: origin at the {origin} end of {axis}", None
    sup = frame_direction(frame, "superior")
    along = None if sup is None else float(sup["xyz".index(axis)])
    if not along:
        if origin == "auto":
            return "low", (f"no frame axis for {axis} declared superior or inferior: origin at the low end of "
                           f"{axis}"), None
        raise ReconstructionError(
            f"--origin {origin} needs a frame that says whether +{axis} is superior or inferior (frame.axes); "
            "or give --origin low|high", code="ORIGIN_UNKNOWN")
    want = "proximal" if origin == "auto" else origin
    high_is_proximal = along > 0
    end = "high" if (want == "proximal") == high_is_proximal else "low"
    sense = "superior" if along > 0 else "inferior"
    return end, f"{want} origin from the frame (+{axis} {sense}): the {end} end of {axis}", want


def reconstruct_mesh(mesh_or_path, *, spacing: float = 10.0, axis: str = "z", shape=None, degree=DEFAULT_DEGREE,
                     multi_loop: str = "largest", report: bool = True, n_surface: int = 20000, seed: int = 0,
                     origin: str = "auto", frame: dict | None = None, progress=None) -> Reconstruction:
    """Reconstruct a muscle solid from a closed surface mesh by the contour method.

    Parameters
    ----------
    mesh_or_path : trimesh.Trimesh or path
        Closed surface in mm (``.stl``, ``.stl.xz`` ...).
    spacing : float
        Contour spacing in mm along ``axis``.
    shape : (n_u, n_v, n_w), optional
        Lattice; default ``(4, 24, contours + 1)``, or ``(5, 24, contours)`` when the
        contours need the harmonic radial map.
    degree : (p_u, p_v, p_w)
    multi_loop : {"largest", "refuse"}
    origin : {"auto", "proximal", "distal", "low", "high"}
        Which end becomes ``w = 0`` (the origin), see :func:`origin_end`.
    frame : dict, optional
        The document frame (``axes`` says which way each axis points).
    progress : callable, optional
        Called with a short message at each stage.

    Raises
    ------
    ReconstructionError
        With a code: ``MESH_*``, ``CONTOUR_*`` or ``RECONSTRUCT_FOLDED`` (the
        fitted solid's det J certificate found a fold, e.g. at a split or
        twisted section).
    """
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    source_bytes = None
    if isinstance(mesh_or_path, (str, Path)):
        mesh = read_mesh(mesh_or_path)
        source_bytes = Path(mesh_or_path).stat().st_size
    else:
        mesh = mesh_or_path
    say(f"mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, volume {mesh.volume / 1000:.1f} cm^3")
    end, how_origin, anatomical = origin_end(origin, frame, axis)
    stack = slice_mesh(mesh, spacing, axis=axis, multi_loop=multi_loop)
    if end == "high":  # w runs from the origin: the contours from the high end down
        stack = ContourStack(stack.contours[::-1], stack.heights[::-1].copy(), stack.axis, stack.events)
    say(f"orientation: {how_origin} (w = 0)")
    say(f"contours: {len(stack.contours)} planes every {spacing:g} mm along {axis}"
        + (f"; {len(stack.events)} multi-loop levels kept their largest loop" if stack.events else ""))
    cvsf = ContourCVSF(stack.contours, ring_points=int(shape[1]) if shape else DEFAULT_SHAPE_V)
    shape = shape or default_shape(cvsf)
    bad = np.flatnonzero(cvsf.star_margins < 0)
    how = "linear radial blend from an axis through kernel centres" if cvsf.radial == "linear" else (
        f"harmonic radial map ({bad.size} crescent contours, at {axis} = "
        f"{', '.join(f'{stack.heights[i]:.0f}' for i in bad[:6])} mm, no point sees whole)")
    say(f"CVSF: {cvsf.n_contours} contours, {cvsf.ring_points} points a ring, {how}")
    solid, fit, samples = fit_solid(cvsf, shape=shape, degree=degree, topology="cylinder")
    say(f"fit: lattice {'x'.join(map(str, solid.shape))} ({solid.n_control_points} control points), steps "
        f"{', '.join(fit.steps)}")
    cert = solid.jacobian_certificate()
    if cert.status == "folded":
        where = np.round(cert.where, 3).tolist()
        height = float(solid.evaluate(np.array([cert.where]))[0, stack.axis])
        raise ReconstructionError(
            f"the fitted solid folds (det J <= 0) near (u, v, w) = {where}, {axis} = {height:.1f} mm: the contours "
            "there cannot be spanned without folding (e.g. a split or twisted section); try --multi-loop refuse to "
            "see split levels, or a finer lattice", code="RECONSTRUCT_FOLDED")
    rep = {}
    if report:
        rep = fit_report(solid, mesh, stack=stack, samples=samples, fit=fit, n_surface=n_surface, seed=seed,
                         source_bytes=source_bytes, certificate=cert)
        d = rep["surface_distance"]["both"]
        say(f"report: surface distance mean {d['mean_mm']:.3f} mm, p95 {d['p95_mm']:.3f} mm, max {d['max_mm']:.2f} mm;"
            f" volume {100 * rep['volume']['relative_error']:+.2f} %; mid-plane area error (median) "
            f"{100 * rep['mid_plane_areas']['median_relative_error']:.2f} %; det J {rep['jacobian']['status']}")
    rep_params = {"spacing_mm": float(spacing), "axis": axis, "shape": list(solid.shape), "degree": list(solid.degree),
                  "multi_loop": multi_loop, "radial": cvsf.radial, "origin_end": end, "origin_decided": how_origin}
    if report:
        rep = {"generator": f"myosolid {__version__}", "parameters": rep_params, **rep}
    say(f"reconstructed in {time.perf_counter() - t0:.1f} s")
    return Reconstruction(solid, fit, samples, cvsf, stack, rep, mesh, anatomical)


def fit_contour_sets(sets: dict, *, shape=None, degree=DEFAULT_DEGREE) -> dict:
    """One solid per contour set: several sets traced at the same levels (e.g. posterior and anterior soleus).

    Parameters
    ----------
    sets : dict of str to sequence of ndarray (M_i, 3)
        Contour stacks by name.

    Returns
    -------
    dict of str to (BSplineSolid, Fit, samples)
    """
    out = {}
    for name, contours in sets.items():
        cvsf = ContourCVSF(contours, ring_points=int(shape[1]) if shape else DEFAULT_SHAPE_V)
        out[name] = fit_solid(cvsf, shape=shape or default_shape(cvsf), degree=degree, topology="cylinder")
    return out


def sha256_of(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def reconstruction_muscle(rec: Reconstruction, *, source_path, name: str, side: str | None = None,
                          species: str | None = None, license: str | None = None, attribution: str | None = None,
                          frame: str | dict | None = None) -> Muscle:
    """Wrap a reconstruction in a muscle document with provenance (``frame``: words, or a full frame dict)."""
    src = {"name": Path(source_path).name, "kind": "real", "sha256": sha256_of(source_path)}
    if license:
        src["license"] = license
    prov = {"method": "contours", "sources": [src],
            "notes": f"Reconstructed by myosolid {__version__} from axial contours every "
                     f"{rec.report['parameters']['spacing_mm']:g} mm along {rec.report['parameters']['axis']}."}
    if license:
        prov["license"] = license
    if attribution:
        prov["attribution"] = attribution
    muscle = {"name": name}
    if rec.origin:
        muscle["origin"] = rec.origin
    if side:
        muscle["side"] = side
    if species:
        muscle["species"] = species
    return Muscle(solids={"whole": rec.record()}, muscle=muscle,
                  frame=dict(frame) if isinstance(frame, dict) else
                  {"description": frame or "the source mesh's frame (mm), unchanged"},
                  provenance=prov)
