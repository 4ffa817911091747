"""Reconstruction: from a closed surface mesh to a fitted solid, a document and a fit report.

data (mesh) -> contours (``_contours``) -> CVSF (``_cvsf``) -> fit (``_fit``) -> solid,
with the report measuring the solid against its source: sample residual,
two-sided surface distance, volume, cross-section areas at planes between the
contours (never used in fitting), the det J certificate, and sizes.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ._basis import BSplineBasis, uniform_knots
from ._contours import ContourStack, SectionAreas, loop_area, loops_at, read_mesh, slice_mesh
from ._cvsf import ContourCVSF, MirroredCVSF
from ._document import Muscle, SolidRecord
from ._errors import ParameterError, ReconstructionError
from ._fit import Fit, fit_solid
from ._frames import frame_direction
from ._kernels import one_blas_thread
from ._solid import BSplineSolid, JacobianCertificate, sample_residual
from ._surfaces import BSplineSurface
from ._tessellate import BoundaryTessellation
from ._typing import FloatArray
from ._version import __version__

__all__ = ["reconstruct_mesh", "fit_report", "fit_contour_sets", "Reconstruction", "closest_points", "DEFAULT_SHAPE_V",
           "DEFAULT_DEGREE", "DEFAULT_TOLERANCE_MM", "choose_lattice", "LatticeChoice", "contour_knots",
           "plane_distances", "fit_stack", "StackFit", "untangle_folded", "origin_end", "lattice_record",
           "sample_solid_surface", "sample_mesh", "check_tolerance", "contour_muscle", "mirrored", "fit_start"]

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


def _split_long(tris: np.ndarray, *, ratio: float = 4.0, limit: int = 4_000_000) -> np.ndarray:
    """The same surface with triangles whose longest edge exceeds ``ratio`` times the median split in two at
    that edge's midpoint, until none does (at most ``limit`` triangles): long slivers (a CAD export's) would
    otherwise make every query's candidate radius large, and the search check nearly every triangle."""
    def longest(t):
        e = np.linalg.norm(t[:, [1, 2, 0]] - t, axis=2)       # edge i joins vertex i and i + 1
        return e.max(axis=1), e.argmax(axis=1)

    size, _ = longest(tris)
    cap = ratio * float(np.median(size))
    for _ in range(64):
        size, which = longest(tris)
        big = np.flatnonzero(size > cap)
        if not big.size or len(tris) + big.size > limit:
            break
        t = tris[big]
        i = which[big]
        a = t[np.arange(len(t)), i]
        b = t[np.arange(len(t)), (i + 1) % 3]
        c = t[np.arange(len(t)), (i + 2) % 3]
        m = 0.5 * (a + b)
        keep = np.ones(len(tris), dtype=bool)
        keep[big] = False
        tris = np.concatenate([tris[keep], np.stack([a, m, c], 1), np.stack([m, b, c], 1)])
    return tris


def closest_points(mesh, points: np.ndarray, *, candidates: int = 24):
    """Exact closest points on a triangle mesh for query points near it.

    Candidate triangles are the ``candidates`` nearest by centroid (a KD-tree);
    the exact point-triangle distance is taken over them, and a point whose
    best candidate is farther than the farthest candidate centroid's reach is
    re-checked against more triangles, so the result is exact, not sampled.
    Triangles are searched in two groups by size (each with its own reach), so
    that a few large ones (a tessellated cap's) do not widen every query's.
    Returns ``(closest, distance)``.
    """
    tris = _split_long(np.asarray(mesh.triangles, dtype=np.float64))
    cen = tris.mean(axis=1)
    reach = np.linalg.norm(tris - cen[:, None], axis=2).max(axis=1)
    large = reach > 2.0 * float(np.median(reach))
    points = np.asarray(points, dtype=np.float64)
    best_d = np.full(len(points), np.inf)
    best_p = np.empty_like(points)
    for group in (np.flatnonzero(~large), np.flatnonzero(large)):
        if group.size:
            _closest_in(tris[group], cen[group], reach[group], points, candidates, best_p, best_d)
    return best_p, best_d


EXACT_FIRST = 4   # candidates taken exactly before the rest are bounded by their centroid distance less their reach


def _closest_in(tris, cen, reach, points, candidates: int, best_p, best_d) -> None:
    """:func:`closest_points` over one group of triangles, improving ``best_p``/``best_d`` in place.

    Of each point's candidates, the nearest few are measured exactly; a further one only where its centroid
    distance less its own reach (a lower bound on its distance) is below the best so far."""
    radius = float(reach.max())
    tree = cKDTree(cen)
    k = min(candidates, len(cen))
    todo = np.arange(len(points))
    if np.isfinite(best_d).any():   # a later group: only points that one of its triangles could bring closer
        near, _ = tree.query(points, k=1)
        todo = todo[np.asarray(near) - radius < best_d]
    pairs = 1 << 20   # point-triangle pairs held at once: memory stays bounded however far the points are
    while todo.size:
        safe = np.zeros(len(todo), dtype=bool)
        step = max(1, pairs // k)
        for s0 in range(0, len(todo), step):
            part = todo[s0:s0 + step]
            dist, idx = tree.query(points[part], k=k)
            idx = np.asarray(idx).reshape(len(part), -1)
            dist = np.asarray(dist).reshape(len(part), -1)
            n_p, kk = idx.shape
            d = np.full((n_p, kk), np.inf)
            q = np.empty((n_p, kk, 3))
            first = min(EXACT_FIRST, kk)

            def exact(pi, ci, part=part, idx=idx, d=d, q=q):
                t = tris[idx[pi, ci]]
                q[pi, ci] = _closest_on_triangles(points[part][pi], t[:, 0], t[:, 1], t[:, 2])
                d[pi, ci] = np.linalg.norm(q[pi, ci] - points[part][pi], axis=1)

            exact(np.repeat(np.arange(n_p), first), np.tile(np.arange(first), n_p))
            bound = np.minimum(d[:, :first].min(axis=1), best_d[part])
            pi, ci = np.nonzero(dist[:, first:] - reach[idx[:, first:]] < bound[:, None])
            exact(pi, ci + first)     # the rest, only where a candidate could beat the best of the first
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


def sample_mesh(mesh, n: int, seed: int) -> np.ndarray:
    import trimesh
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts)


def sample_solid_surface(tess: BoundaryTessellation, solid: BSplineSolid, n: int, seed: int):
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
    sp, suvw = sample_solid_surface(tess, solid, n_surface, seed)
    mp = sample_mesh(mesh, n_surface, seed + 1)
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
    enclosed = abs(float(mesh.volume))     # an inside-out (consistently wound) mesh encloses as much
    out["volume"] = {"solid_mm3": vol, "mesh_mm3": enclosed, "relative_error": float(vol / enclosed - 1.0)}
    # cross-sections midway between the contours used (never fitted)
    mids = 0.5 * (stack.heights[1:] + stack.heights[:-1])
    v, e, fe = np.asarray(mesh.vertices), np.asarray(mesh.edges_unique), np.asarray(mesh.faces_unique_edges)
    solid_area = SectionAreas(tess.positions, tess.faces, stack.axis)    # the tessellation is wound outwards
    rows = []
    for h in mids:
        la = sum(abs(loop_area(lp, stack.axis)) for lp in loops_at(v, e, fe, stack.axis, float(h)))
        lb = solid_area(float(h))
        if la > 0:
            rows.append((float(h), la, lb, lb / la - 1.0))
    errs = np.abs([r[3] for r in rows])
    out["mid_plane_areas"] = {
        "method": "areas of the mesh's and the solid's sections midway between the contours used; no area is "
                  "fitted (a lattice chosen by tolerance measured its distance error in these planes)",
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


# ------------------------------------------------------------------ lattices by tolerance
DEFAULT_TOLERANCE_MM = 0.3
LATERAL_POINTS = 64          # ring resolution of the CVSF's lateral surface when the lattice is chosen
CURVATURE_SPACING = 0.8      # how far the ring points follow the contours' bends (0: arc length)
RING_START, RING_STEP, RING_MAX = 16, 4, 64
RING_SHARE = 0.35           # share of the tolerance the error at the contour planes may take
MIN_PLANE_GAP_MM = 1.25      # planes are inserted only into gaps at least twice this
SATURATION = 0.05            # a refinement that improves the p95 by less than this share is not pursued
MIN_TOLERANCE_MM = 0.01      # finer than any mesh's own faceting: refused before work
MAX_CONTROL_POINTS = 60000   # the search stops refining here (a lattice this size is 12 MB of JSON)
MAX_LOOP_POINTS = 20000      # in-plane distances use at most this many points a loop
RING_FIT_POINTS = 16         # points a v span of the lateral surface each least-squares ring is fitted to


def contour_knots(w_params: FloatArray, degree: int = 3) -> BSplineBasis:
    """A clamped basis with one function per contour and knots averaged from the contours' parameters
    (de Boor's averaging), so the basis maxima, where the samples sit, follow the contours even where
    their spacing is uneven."""
    t = np.asarray(w_params, dtype=np.float64)
    inner = np.array([t[j + 1:j + degree + 1].mean() for j in range(len(t) - degree - 1)])
    return BSplineBasis(degree, np.r_[[0.0] * (degree + 1), inner, [1.0] * (degree + 1)], axis="w")


def _to_polyline(q: FloatArray, poly: FloatArray) -> FloatArray:
    """Distance from points q (N, 2) to the closed polyline poly (M, 2), whose segments are short (see
    :func:`plane_distances`): exact over the 8 segments with the nearest midpoints."""
    a, b = poly, np.roll(poly, -1, axis=0)
    mid = 0.5 * (a + b)
    k = min(8, len(mid))
    _, idx = cKDTree(mid).query(q, k=k)
    idx = np.asarray(idx).reshape(len(q), -1)
    pa, ab = a[idx], (b - a)[idx]
    t = np.clip(np.einsum("nkd,nkd->nk", q[:, None] - pa, ab) / np.maximum(np.einsum("nkd,nkd->nk", ab, ab),
                                                                            1e-300), 0.0, 1.0)
    return np.linalg.norm(pa + t[..., None] * ab - q[:, None], axis=2).min(axis=1)


def _even(poly: FloatArray, step: float) -> FloatArray:
    """Points every ``step`` along a closed polyline (from its first point)."""
    closed = np.vstack([poly, poly[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1], step)
    i = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(seg) - 1)
    f = (t - s[i]) / np.where(seg[i] > 0, seg[i], 1.0)
    return closed[i] + f[:, None] * (closed[i + 1] - closed[i])


def plane_distances(section: FloatArray, ring: FloatArray, axis: int, *, step: float = 0.25) -> FloatArray:
    """Two-sided in-plane distances between two closed loops in one plane: points every ``step`` mm on each,
    to the other cut into segments of at most ``step`` (so the nearest midpoints find the nearest segment)."""
    keep = [d for d in range(3) if d != axis]
    loops = [section[:, keep], ring[:, keep]]
    # at most MAX_LOOP_POINTS a loop, whatever its size (a mesh in the wrong units stays bounded)
    steps = [max(step, float(np.linalg.norm(np.roll(x, -1, axis=0) - x, axis=1).sum()) / MAX_LOOP_POINTS)
             for x in loops]
    a, b = (_even(x, st) for x, st in zip(loops, steps, strict=True))
    return np.concatenate([_to_polyline(a, b), _to_polyline(b, a)])


def _plane_w(heights) -> FloatArray:
    """w of each contour plane: its height along the slice axis, scaled to [0, 1] from the first plane."""
    h = np.asarray(heights, dtype=np.float64)
    return (h - h[0]) / (h[-1] - h[0])


@dataclass
class _Lateral:
    """The solid's lateral surface (u = 1) for a ring resolution and contour set, without the interior."""

    surface: BSplineSurface
    h0: float
    h1: float

    def ring_at(self, h: float, n: int = 512) -> FloatArray:
        # w is linear in height (the CVSF's w is the planes' height; the spline space holds linear functions)
        w = (float(h) - self.h0) / (self.h1 - self.h0)
        return self.surface.evaluate_grid(np.arange(n) / n, np.array([w]))[:, 0]


def fitted_rims(cvsf: ContourCVSF, bv: BSplineBasis, w: FloatArray, axis: int) -> FloatArray:
    """The rim samples (u = 1) of a lattice with v basis ``bv`` at the rows ``w`` (contour planes), shape
    (n_v, len(w), 3).

    Each row's samples are the values at the v basis maxima of the least-squares spline in ``bv`` through the
    CVSF's lateral ring (``RING_FIT_POINTS`` points a span), so that interpolating them, as the fit does, gives
    that spline. Interpolating the lateral ring itself leaves the error between the samples; the
    least-squares ring spreads it, so fewer ring points meet a tolerance. The heights along ``axis`` are the
    lateral surface's own (the planes'), exactly.
    """
    import scipy.linalg

    w = np.asarray(w, dtype=np.float64)
    dense = np.arange(RING_FIT_POINTS * bv.n) / (RING_FIT_POINTS * bv.n)
    target = cvsf.lateral.evaluate_grid(dense, w)                          # (D, W, 3)
    coef = scipy.linalg.lstsq(bv.dense(dense), target.reshape(len(dense), -1))[0]
    vm = bv.maxima()
    rims = (bv.dense(vm) @ coef).reshape(bv.n, len(w), 3)
    rims[..., axis] = cvsf.lateral.evaluate_grid(vm, w)[..., axis]
    return rims


def _lateral(cvsf: ContourCVSF, n_v: int, heights, axis: int, degree=DEFAULT_DEGREE) -> _Lateral:
    bv = BSplineBasis(degree[1], uniform_knots(n_v, degree[1], periodic=True), periodic=True, axis="v")
    bw = contour_knots(cvsf.w_params, degree[2])
    vm, wm = bv.maxima(), bw.maxima()
    pts = fitted_rims(cvsf, bv, wm, axis)
    cp = np.linalg.solve(bv.dense(vm), pts.reshape(n_v, -1)).reshape(n_v, bw.n, 3)
    cp = np.linalg.solve(bw.dense(wm), cp.transpose(1, 0, 2).reshape(bw.n, -1)).reshape(bw.n, n_v, 3)
    return _Lateral(BSplineSurface((bv, bw), cp.transpose(1, 0, 2)), float(heights[0]), float(heights[-1]))


@dataclass
class LatticeChoice:
    """What :func:`choose_lattice` chose, and why."""

    ring_points: int
    heights: list
    contours: list
    inserted: list
    rounds: list
    met: bool
    stopped: str = ""
    untangled: list = field(default_factory=list)   # plane sections whose interior samples were moved


def _size(n_v: int, planes: int, n_u: int = 5) -> int:
    return n_u * n_v * planes


class _Sections:
    """The mesh's loop at a plane, by the stack's multi-loop policy (events recorded), cut once per height.

    ``pick(h, loops, areas)`` chooses the loop (an index, or None for no loop there); the default is the
    largest. A branch of a branched muscle picks its own loop (``_branches``).
    """

    def __init__(self, mesh, stack: ContourStack, multi_loop: str, pick=None) -> None:
        self.v = np.asarray(mesh.vertices)
        self.e, self.fe = np.asarray(mesh.edges_unique), np.asarray(mesh.faces_unique_edges)
        self.axis, self.policy, self.events = stack.axis, multi_loop, stack.events
        self.pick = pick
        self.cut: dict = {}

    def __call__(self, h: float):
        if h not in self.cut:
            loops = loops_at(self.v, self.e, self.fe, self.axis, float(h))
            self.cut[h] = None
            if loops:
                areas = [abs(loop_area(lp, self.axis)) for lp in loops]
                best = int(np.argmax(areas)) if self.pick is None else self.pick(float(h), loops, areas)
                if best is not None:
                    self.cut[h] = (loops, areas, best)
        got = self.cut[h]
        return None if got is None else got[0][got[2]]

    def take(self, h: float):
        """The loop at h as a contour of the stack: the policy applies (a refusal raises, as slicing does)."""
        loop = self(h)
        loops, areas, best = self.cut[h]
        if len(loops) > 1 and self.pick is None:
            if self.policy == "refuse":
                raise ReconstructionError(
                    f"the plane {'xyz'[self.axis]} = {h:.2f} mm (inserted by the lattice search) cuts the mesh in "
                    f"{len(loops)} loops; the contour method needs one loop per level (use --multi-loop largest to "
                    "keep the largest)", code="CONTOUR_MULTI_LOOP")
            self.events.append({"height_mm": float(h), "loops": len(loops), "kept_area_mm2": float(areas[best]),
                                "dropped_area_mm2": float(sum(areas) - areas[best]), "policy": "largest",
                                "inserted": True})
        return loop


def choose_lattice(mesh, stack: ContourStack, tolerance: float, *, multi_loop: str = "largest",
                   degree=DEFAULT_DEGREE, say=None, pick=None, _sections: _Sections | None = None) -> LatticeChoice:
    """Ring resolution and contour planes (w knots) meeting ``tolerance`` with the fewest control points.

    ``tolerance`` is the p95 of the two-sided distance to the mesh, measured in the contour planes and
    midway between them (the mean target is a third of it). Each round fits the lateral surface alone
    (the solid's u = 1 face depends only on its u = 1 samples): while the error at the contour planes
    (between ring samples) is over ``RING_SHARE`` of the tolerance (p95, and of the mean target), the
    ring gets ``RING_STEP`` more points; then each gap whose mid-plane p95 exceeds the tolerance gets a
    contour plane in its middle (a knot inserted there, the mesh cut exactly, by the ``multi_loop``
    policy). A ring step that improves the contour planes' p95 by less than ``SATURATION`` ends the ring
    steps; planes that improve the p95 by less are taken out again and no more are inserted.
    Each ring is the least-squares spline of the lattice's ring basis (:func:`fitted_rims`). It stops
    when the targets are met, nothing is left to refine, or the next step would pass
    ``MAX_CONTROL_POINTS``; ``met`` is False then and ``stopped`` says why. A stack of fewer contours
    than the w degree + 1 first gets planes in its widest gaps (one basis function per contour).
    ``pick(h, loops, areas)`` chooses the mesh's loop at an inserted or measured plane (default: the largest).
    """
    say = say or (lambda m: None)
    a = stack.axis
    sections = _sections or _Sections(mesh, stack, multi_loop, pick)
    heights, contours = [float(h) for h in stack.heights], list(stack.contours)
    inserted: list[float] = []
    while len(heights) < degree[2] + 1:
        i = int(np.argmax(np.abs(np.diff(heights))))
        mid = 0.5 * (heights[i] + heights[i + 1])
        if sections(mid) is None:
            raise ReconstructionError(f"no loop at {'xyz'[a]} = {mid:.2f} mm to complete the stack",
                                      code="CONTOUR_TOO_FEW")
        heights.insert(i + 1, mid)
        contours.insert(i + 1, sections.take(mid))
        inserted.append(mid)
    n_v = RING_START
    rounds: list[dict] = []
    met = ring_saturated = planes_saturated = False
    stopped = "not met: the search ran out of rounds"
    state = None            # the measured round: (ring_d, between, mean, p95)
    undo = None             # the set before the last insertion, with its measured round
    last_ring = None        # (n_v, planes, contour-plane p95) of the last measured round
    lateral_of: list | None = None   # the planes of the CVSF built last
    for _ in range(60):
        if state is None:
            if lateral_of != heights:   # only the lateral surface is measured: no axis, no interior map
                cvsf = ContourCVSF(contours, ring_points=LATERAL_POINTS, radial="linear", axis="centroid",
                                   curvature_spacing=CURVATURE_SPACING, w_params=_plane_w(heights))
                lateral_of = list(heights)
            lat = _lateral(cvsf, n_v, heights, a, degree)
            ring_d = np.concatenate([plane_distances(c, lat.ring_at(h), a)
                                     for h, c in zip(heights, contours, strict=True)])
            mids = 0.5 * (np.asarray(heights[1:]) + np.asarray(heights[:-1]))
            between = [plane_distances(sec, lat.ring_at(h), a) if (sec := sections(h)) is not None else np.zeros(0)
                       for h in mids]
            all_d = np.concatenate([ring_d, *between])
            state = (ring_d, between, float(all_d.mean()), float(np.percentile(all_d, 95)))
            ring_d, between, mean, p95 = state
            ring_p95 = float(np.percentile(ring_d, 95))
            rounds.append({"ring_points": n_v, "planes": len(heights), "mean_mm": mean, "p95_mm": p95,
                           "at_contours": {"mean_mm": float(ring_d.mean()), "p95_mm": ring_p95}})
            say(f"lattice: {n_v} points a ring, {len(heights)} planes: in-plane distance mean {mean:.3f} mm, "
                f"p95 {p95:.3f} mm (at the contour planes {ring_d.mean():.3f} / {ring_p95:.3f} mm)")
            if undo is not None:
                if p95 > (1.0 - SATURATION) * undo[3][3]:
                    # the planes just inserted did not pay: take them out again and insert no more
                    heights, contours, inserted, state = undo
                    rounds[-1]["step"] = f"planes taken out again: they improved the p95 by less than " \
                                         f"{100 * SATURATION:g} %"
                    say(f"lattice: those planes improved the p95 by less than {100 * SATURATION:g} %: taken out")
                    planes_saturated = True
                undo = None
            elif last_ring is not None and last_ring[1] == len(heights) and last_ring[0] == n_v - RING_STEP \
                    and ring_p95 > (1.0 - SATURATION) * last_ring[2]:
                ring_saturated = True   # more ring points no longer pay (the contours' own detail, the CVSF)
            last_ring = (n_v, len(heights), float(np.percentile(state[0], 95)))
        ring_d, between, mean, p95 = state
        ring_p95 = float(np.percentile(ring_d, 95))
        ring_over = ring_p95 > RING_SHARE * tolerance or ring_d.mean() > RING_SHARE * tolerance / 3
        ring_room = (n_v < RING_MAX and not ring_saturated
                     and _size(n_v + RING_STEP, len(heights)) <= MAX_CONTROL_POINTS)
        if ring_over and ring_room:
            # interpolation error falls like n^-4: jump most of the way, in whole steps, then step
            ratio = max(ring_p95 / (RING_SHARE * tolerance), ring_d.mean() / (RING_SHARE * tolerance / 3))
            want = RING_STEP * int(np.ceil(n_v * ratio ** 0.25 / RING_STEP))
            jump = int(np.clip(want - RING_STEP, n_v + RING_STEP, RING_MAX))
            while jump > n_v + RING_STEP and _size(jump, len(heights)) > MAX_CONTROL_POINTS:
                jump -= RING_STEP
            n_v = jump
            state = None
            continue
        if p95 <= tolerance and mean <= tolerance / 3:
            met = True
            stopped = "the targets are met" + (
                "" if not ring_over else f" (the contour planes alone over {100 * RING_SHARE:g} % of the tolerance: "
                                         "more ring points did not pay)")
            break
        gaps = np.abs(np.diff(heights))
        mids = 0.5 * (np.asarray(heights[1:]) + np.asarray(heights[:-1]))
        bad = [i for i, d in enumerate(between) if d.size and np.percentile(d, 95) > tolerance
               and gaps[i] >= 2 * MIN_PLANE_GAP_MM]
        if bad and not planes_saturated and _size(n_v, len(heights) + len(bad)) > MAX_CONTROL_POINTS:
            stopped = f"not met: more planes would pass {MAX_CONTROL_POINTS} control points"
            break
        if not bad or planes_saturated:
            if ring_room:
                n_v += RING_STEP
                state = None
                continue
            stopped = ("not met: more ring points and planes no longer pay (the mesh's own detail between and "
                       "within the contours)" if ring_saturated or planes_saturated else
                       f"not met: at {RING_MAX} points a ring with no gap left to split")
            break
        undo = (list(heights), list(contours), list(inserted), state)
        for i in sorted(bad, reverse=True):
            heights.insert(i + 1, float(mids[i]))
            contours.insert(i + 1, sections.take(float(mids[i])))
            inserted.append(float(mids[i]))
        state = None
    say(f"lattice: {n_v} points a ring, {len(heights)} planes; {stopped}")
    return LatticeChoice(n_v, heights, contours, sorted(inserted), rounds, met, stopped)


def check_tolerance(tolerance, shape) -> float:
    """The tolerance asked for (or the default when no shape fixes the lattice), checked."""
    if shape is not None:
        if tolerance is not None:
            raise ParameterError("tolerance and shape: give one (a tolerance chooses the lattice)")
        if isinstance(shape, str) and shape != "uniform":
            raise ParameterError(f"shape: got {shape!r}; need (n_u, n_v, n_w) or 'uniform'")
        return np.nan
    try:
        tol = DEFAULT_TOLERANCE_MM if tolerance is None else float(tolerance)
    except (TypeError, ValueError):
        tol = np.nan
    if not np.isfinite(tol) or tol < MIN_TOLERANCE_MM:
        raise ParameterError(f"tolerance: got {tolerance!r}; need a distance of at least {MIN_TOLERANCE_MM} mm "
                             "(finer is below any mesh's own faceting)")
    return tol


def untangle_folded(fit: Fit, samples: np.ndarray, solid: BSplineSolid, cert, axis: int, say=None):
    """A folded solid's plane sections untangled (:meth:`Fit.untangle_sections`), refitted and re-certified.

    Returns (samples, solid, certificate, record): untouched when the certificate found no fold or no
    section needed moving; ``record`` lists each moved section (its height, the largest sample move, and
    its smallest scaled section Jacobian before and after, as shares of the median). ``say`` gets a
    progress line saying how many sections moved, and by how much.
    """
    if cert.status != "folded":
        return samples, solid, cert, []
    moved_samples, moved = fit.untangle_sections(samples, np.eye(3)[axis])
    if not moved:
        return samples, solid, cert, []
    solid = fit.solid(moved_samples, method="partitioned")
    grid = moved_samples.reshape(*fit.shape, 3)
    record = [{"at_mm": float(grid[0, 0, m["index"], axis]), "moved_mm": m["moved_mm"],
               "jacobian_share_before": m["before"], "jacobian_share_after": m["after"]} for m in moved]
    cert = solid.jacobian_certificate()
    if say is not None:
        say(f"fit: det J folded; {len(record)} plane sections untangled, their interior samples moved in the "
            f"plane (at most {max(r['moved_mm'] for r in record):.2f} mm), det J {cert.status}")
    return moved_samples, solid, cert, record


def _fit_chosen(mesh, stack: ContourStack, choice: LatticeChoice, degree, say, *, multi_loop: str = "largest",
                repairs: int = 6, pick=None, untangle: bool = True):
    """The solid on a chosen lattice; a fold untangles the plane sections (unless not ``untangle``), then inserts a
    contour plane in the gap holding it (up to ``repairs``)."""
    tries: list[dict] = []
    maps: dict = {}
    sections = _Sections(mesh, stack, multi_loop, pick)
    a = stack.axis
    arc = None
    while True:
        cvsf = ContourCVSF(choice.contours, ring_points=LATERAL_POINTS, curvature_spacing=CURVATURE_SPACING,
                           interior_points=choice.ring_points, harmonic_cache=maps, arc_of_v=arc,
                           w_params=_plane_w(choice.heights))
        arc = cvsf.arc_of_v
        n_u = 4 if cvsf.radial == "linear" else 5
        bases = (BSplineBasis(degree[0], uniform_knots(n_u, degree[0]), axis="u"),
                 BSplineBasis(degree[1], uniform_knots(choice.ring_points, degree[1], periodic=True), periodic=True,
                              axis="v"),
                 contour_knots(cvsf.w_params, degree[2]))
        fit = Fit(bases, "cylinder")
        grid = cvsf.on_grid(*fit.sample_grid)
        # the rim by least squares, the difference blended in linearly in u (as the CVSF blends its own rim's)
        grid += fit.sample_grid[0][:, None, None, None] * (fitted_rims(cvsf, bases[1], fit.sample_grid[2], a)
                                                            - grid[-1])[None]
        samples = grid.reshape(-1, 3)
        solid = fit.solid(samples, method="partitioned")
        cert = solid.jacobian_certificate()
        choice.untangled = []
        if untangle:
            samples, solid, cert, choice.untangled = untangle_folded(fit, samples, solid, cert, a, say)
        if cert.status != "folded" or len(tries) >= repairs:
            return solid, fit, samples, cvsf, cert, tries
        h = float(solid.evaluate(np.array([cert.where]))[0, a])
        hs = np.asarray(choice.heights)
        lo, hi = np.minimum(hs[:-1], hs[1:]), np.maximum(hs[:-1], hs[1:])
        holding = np.flatnonzero((lo <= h) & (h <= hi))
        j = int(holding[0] if holding.size else np.argmin(np.minimum(np.abs(lo - h), np.abs(hi - h)))) + 1
        tries.append({"folded_at_mm": h, "where": [float(x) for x in cert.where]})
        mid = 0.5 * (hs[j] + hs[j - 1])
        if abs(hs[j] - hs[j - 1]) < 2 * MIN_PLANE_GAP_MM or sections(mid) is None:
            return solid, fit, samples, cvsf, cert, tries
        choice.heights.insert(j, float(mid))
        choice.contours.insert(j, sections.take(float(mid)))
        choice.inserted.append(float(mid))
        say(f"fit: det J folds at {'xyz'[a]} = {h:.1f} mm; a contour plane inserted at {mid:.1f} mm")


def lattice_record(choice: LatticeChoice, tol: float, solid: BSplineSolid, tries) -> dict:
    return {"tolerance_mm": tol, "target": {"p95_mm": tol, "mean_mm": tol / 3},
            "ring_points": choice.ring_points, "ring_spacing": f"curvature {CURVATURE_SPACING:g}",
            "ring_fit": f"least squares in the ring basis, through the lateral surface at {RING_FIT_POINTS} points "
                        "a span",
            "planes": len(choice.heights), "inserted_planes_mm": sorted(choice.inserted),
            "w_knots": "averaged from the contour parameters (one basis function per contour)",
            "met_in_planes": choice.met, "stopped": choice.stopped, "rounds": choice.rounds,
            "fold_repairs": tries, "shell_control_points": int(solid.shape[1] * solid.shape[2]),
            "why": f"the fewest ring points whose error at the contour planes is within {100 * RING_SHARE:g} % of "
                   "the tolerance (p95, and of the mean target), then contour planes inserted midway into each "
                   "gap whose in-plane p95 exceeds it; steps improving the p95 by less than "
                   f"{100 * SATURATION:g} % are not pursued"}


@dataclass
class Reconstruction:
    """What :func:`reconstruct_mesh` made: the solid, its fit, CVSF, contours and report."""

    solid: BSplineSolid
    fit: Fit
    samples: np.ndarray
    cvsf: ContourCVSF | MirroredCVSF   # mirrored where the origin is not the end the fit ran from (:func:`fit_start`)
    stack: ContourStack
    report: dict
    mesh: object
    origin: str | None = None  # "proximal" or "distal" where the frame decided w = 0

    def record(self, solid_id: str = "whole", fibre_group: str | None = "whole") -> SolidRecord:
        return SolidRecord(solid_id, self.solid, name="whole muscle", fibre_group=fibre_group,
                           sample_parameters=self.fit.sample_parameters, sample_points=self.samples,
                           fit_report=self.report)


ORIGIN_CHOICES = ("auto", "proximal", "distal", "low", "high")


def _superior_along(frame: dict | None, axis: str) -> float | None:
    """The superior direction's component along the slice axis (its sign says which end is proximal); None or
    0 where the frame does not say."""
    sup = frame_direction(frame, "superior")
    return None if sup is None else float(sup["xyz".index(axis)])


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
    along = _superior_along(frame, axis)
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


def fit_start(frame: dict | None, axis: str) -> tuple[str, str]:
    """The end of the slice axis a contour fit runs from, whichever end is the origin: ``("low" | "high", how)``.

    The proximal (superior) end where the frame says which way the axis points, else the high end; the
    origin is then put at either end by :func:`mirrored`, so that both give one solid.
    """
    along = _superior_along(frame, axis)
    if not along:
        return "high", f"the high end of {axis}"
    end = "high" if along > 0 else "low"
    return end, f"the proximal end (the {end} end of {axis})"


@dataclass
class StackFit:
    """One solid fitted through a contour stack (:func:`fit_stack`)."""

    solid: BSplineSolid
    fit: Fit
    samples: np.ndarray
    cvsf: ContourCVSF | MirroredCVSF
    stack: ContourStack      # with the planes the lattice search inserted
    cert: JacobianCertificate
    choice: LatticeChoice | None
    tries: list
    untangled: list = field(default_factory=list)


def fit_stack(mesh, stack: ContourStack, *, shape=None, tolerance: float | None = None, degree=DEFAULT_DEGREE,
              multi_loop: str = "largest", pick=None, say=None, label: str = "") -> StackFit:
    """Fit one solid through a contour stack of ``mesh``: lattice by ``tolerance``, or the fixed ``shape``.

    ``pick`` chooses the mesh's loop at planes the search inserts (see :func:`choose_lattice`); ``label``
    names the part in messages. Raises ``RECONSTRUCT_FOLDED`` when the certificate finds a fold.
    """
    say = say or (lambda m: None)
    axis = "xyz"[stack.axis]
    tol = check_tolerance(tolerance, shape)
    choice = None
    if shape is None:
        choice = choose_lattice(mesh, stack, tol, multi_loop=multi_loop, degree=degree, say=say, pick=pick)
        stack = ContourStack(choice.contours, np.array(choice.heights), stack.axis, stack.events)
        solid, fit, samples, cvsf, cert, tries = _fit_chosen(mesh, stack, choice, degree, say, multi_loop=multi_loop,
                                                             pick=pick)
        stack = ContourStack(choice.contours, np.array(choice.heights), stack.axis, stack.events)
    else:
        if isinstance(shape, str):
            cvsf = ContourCVSF(stack.contours, ring_points=DEFAULT_SHAPE_V)
            shape = default_shape(cvsf)
        else:
            cvsf = ContourCVSF(stack.contours, ring_points=int(shape[1]), interior_points=int(shape[1]))
        solid, fit, samples = fit_solid(cvsf, shape=shape, degree=degree, topology="cylinder")
        cert = solid.jacobian_certificate()
        tries = []
        # a fixed lattice is untangled too (its planes stay: no contour plane is inserted)
        samples, solid, cert, untangled = untangle_folded(fit, samples, solid, cert, stack.axis, say)
    bad = np.flatnonzero(cvsf.star_margins < 0)
    how = "linear radial blend from an axis through kernel centres" if cvsf.radial == "linear" else (
        f"harmonic radial map ({bad.size} crescent contours, at {axis} = "
        f"{', '.join(f'{stack.heights[i]:.0f}' for i in bad[:6])} mm, no point sees whole)")
    say(f"CVSF: {cvsf.n_contours} contours, {cvsf.ring_points} points a ring, {how}")
    say(f"fit: lattice {'x'.join(map(str, solid.shape))} ({solid.n_control_points} control points), steps "
        f"{', '.join(fit.steps)}")
    if cert.status == "folded":
        where = np.round(cert.where, 3).tolist()
        height = float(solid.evaluate(np.array([cert.where]))[0, stack.axis])
        why = ("at the outer surface (u = 1), where the radial lines meet it almost tangentially (a thin "
               "protrusion of the sections, such as a spike, does this)" if cert.where[0] >= 1.0 else
               "inside: the sections there cannot be spanned without folding, even with their interior samples "
               "moved (e.g. a split, twisted or very thin section, such as a sheet a few mm thick)")
        raise ReconstructionError(
            f"{label}the fitted solid folds (det J <= 0) near (u, v, w) = {where}, {axis} = {height:.1f} mm, {why}; "
            "try --multi-loop refuse to see split levels, another lattice (--tolerance, --shape), or a mesh "
            "smoothed of such a feature", code="RECONSTRUCT_FOLDED")
    return StackFit(solid, fit, samples, cvsf, stack, cert, choice, tries,
                    choice.untangled if choice is not None else untangled)


def mirrored(sf: StackFit) -> StackFit:
    """A stack fit seen from the other end of its stack: the solid ``V'(u, v, w) = V(u, 1 - v, 1 - w)``, exactly.

    The control points and samples are permuted (none moves: the same solid, run the other way along w, and
    along v so that it stays right-handed); the fit is the factorisation of the reversed bases, the stack and
    the planes chosen run the other way, and the certificate and fold repairs name the mirrored parameters.
    """
    solid, orders = sf.solid.reversed((1, 2))
    fit = Fit(solid.bases, sf.fit.topology, tolerances=sf.fit.tolerances)
    grid = sf.samples.reshape(*sf.fit.shape, 3)
    samples = np.ascontiguousarray(grid[:, orders[1]][:, :, orders[2]].reshape(-1, 3))

    def flip(where):
        return (float(where[0]), float((1.0 - where[1]) % 1.0), float(1.0 - where[2]))

    cert = replace(sf.cert, where=flip(sf.cert.where))
    stack = ContourStack(sf.stack.contours[::-1], sf.stack.heights[::-1].copy(), sf.stack.axis, sf.stack.events)
    choice = None if sf.choice is None else replace(sf.choice, heights=sf.choice.heights[::-1],
                                                    contours=sf.choice.contours[::-1])
    tries = [{**t, "where": list(flip(t["where"]))} for t in sf.tries]
    cvsf = sf.cvsf.base if isinstance(sf.cvsf, MirroredCVSF) else MirroredCVSF(sf.cvsf)
    return StackFit(solid, fit, samples, cvsf, stack, cert, choice, tries, sf.untangled)


@one_blas_thread()
def reconstruct_mesh(mesh_or_path, *, spacing: float = 10.0, axis: str = "z", shape=None, degree=DEFAULT_DEGREE,
                     tolerance: float | None = None, multi_loop: str = "largest", report: bool = True,
                     n_surface: int = 20000, seed: int = 0,
                     origin: str = "auto", frame: dict | None = None, progress=None,
                     stack: ContourStack | None = None) -> Reconstruction:
    """Reconstruct a muscle solid from a closed surface mesh by the contour method.

    Parameters
    ----------
    mesh_or_path : trimesh.Trimesh or path
        Closed surface in mm (``.stl``, ``.stl.xz`` ...).
    spacing : float
        Contour spacing in mm along ``axis``.
    shape : (n_u, n_v, n_w) or "uniform", optional
        A fixed lattice with uniform knots, ``n_v`` points a ring in the CVSF too; ``"uniform"`` is
        ``(4, 24, contours + 1)``, or ``(5, 24, contours)`` with the harmonic radial map. Without it
        the lattice is chosen by ``tolerance`` (:func:`choose_lattice`).
    tolerance : float, optional
        The p95 two-sided distance to meet (mm; the mean target is a third of it), default
        ``DEFAULT_TOLERANCE_MM``: chooses the ring resolution and inserts contour planes (w knots)
        where the error is; the report's ``parameters.lattice`` says what was chosen and why.
    degree : (p_u, p_v, p_w)
    multi_loop : {"largest", "refuse"}
    origin : {"auto", "proximal", "distal", "low", "high"}
        Which end becomes ``w = 0`` (the origin), see :func:`origin_end`.
    frame : dict, optional
        The document frame (``axes`` says which way each axis points).
    progress : callable, optional
        Called with a short message at each stage.
    stack : ContourStack, optional
        The contours, in increasing height, when the caller sliced the mesh already (the branch policy).

    Raises
    ------
    ReconstructionError
        With a code: ``MESH_*``, ``CONTOUR_*`` or ``RECONSTRUCT_FOLDED`` (the
        fitted solid's det J certificate found a fold, e.g. at a split or
        twisted section).
    """
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    tol = check_tolerance(tolerance, shape)   # before any work
    source_bytes = None
    if isinstance(mesh_or_path, (str, Path)):
        mesh = read_mesh(mesh_or_path)
        source_bytes = Path(mesh_or_path).stat().st_size
    else:
        mesh = mesh_or_path
    say(f"mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, volume {abs(mesh.volume) / 1000:.1f} "
        "cm^3")
    end, how_origin, anatomical = origin_end(origin, frame, axis)
    if stack is None:
        stack = slice_mesh(mesh, spacing, axis=axis, multi_loop=multi_loop)
    # The fit runs from one end whichever end is the origin (the CVSF aligns each contour with the one before
    # it), so that both origins give the same solid: the other origin gets it mirrored, w and v reversed.
    start, how_start = fit_start(frame, axis)
    if start == "high":
        stack = ContourStack(stack.contours[::-1], stack.heights[::-1].copy(), stack.axis, stack.events)
    say(f"orientation: {how_origin} (w = 0)" + (f"; fitted from {how_start}, then w and v reversed"
                                                 if end != start else ""))
    say(f"contours: {len(stack.contours)} planes every {spacing:g} mm along {axis}"
        + (f"; {len(stack.events)} multi-loop levels kept their largest loop" if stack.events else ""))
    sf = fit_stack(mesh, stack, shape=shape, tolerance=tolerance, degree=degree, multi_loop=multi_loop, say=say)
    if end != start:
        sf = mirrored(sf)
    solid, fit, samples, cvsf, stack, cert, choice, tries = (sf.solid, sf.fit, sf.samples, sf.cvsf, sf.stack, sf.cert,
                                                             sf.choice, sf.tries)
    rep = {}
    if report:
        rep = fit_report(solid, mesh, stack=stack, samples=samples, fit=fit, n_surface=n_surface, seed=seed,
                         source_bytes=source_bytes, certificate=cert)
        d = rep["surface_distance"]["both"]
        say(f"report: surface distance mean {d['mean_mm']:.3f} mm, p95 {d['p95_mm']:.3f} mm, max {d['max_mm']:.2f} mm;"
            f" volume {100 * rep['volume']['relative_error']:+.2f} %; mid-plane area error (median) "
            f"{100 * rep['mid_plane_areas']['median_relative_error']:.2f} %; det J {rep['jacobian']['status']}"
            + (" (the certificate neither proved det J > 0 nor found a fold within its subdivision budget)"
               if rep["jacobian"]["status"] == "undecided" else ""))
    rep_params: dict = {"spacing_mm": float(spacing), "axis": axis, "shape": list(solid.shape),
                        "degree": list(solid.degree),
                  "multi_loop": multi_loop, "radial": cvsf.radial, "origin_end": end, "origin_decided": how_origin,
                  "fit_start": start, "mirrored": end != start}
    if choice is not None:
        rep_params["lattice"] = lattice_record(choice, tol, solid, tries)
        if report:
            d = rep["surface_distance"]["both"]
            met = bool(d["p95_mm"] <= tol and d["mean_mm"] <= tol / 3)
            rep_params["lattice"]["met"] = met
            say(f"tolerance {tol:g} mm (mean {tol / 3:.3g} mm): {'met' if met else 'NOT met'} by the surface distance "
                f"({d['mean_mm']:.3f} / {d['p95_mm']:.3f} mm)")
    else:
        rep_params["lattice"] = {"fixed": list(solid.shape), "w_knots": "uniform"}
    if sf.untangled:
        rep_params["untangled_sections"] = sf.untangled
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


def contour_muscle(solids: dict, *, source_path, name: str, notes: str, origin: str | None = None,
                   side: str | None = None, species: str | None = None, license: str | None = None,
                   attribution: str | None = None, frame: str | dict | None = None, links=()) -> Muscle:
    """A muscle document of solids reconstructed from a mesh's contours, with provenance (``frame``: words,
    or a full frame dict)."""
    src = {"name": Path(source_path).name, "kind": "real", "sha256": sha256_of(source_path)}
    if license:
        src["license"] = license
    prov = {"method": "contours", "sources": [src], "notes": notes}
    if license:
        prov["license"] = license
    if attribution:
        prov["attribution"] = attribution
    muscle = {"name": name}
    if origin:
        muscle["origin"] = origin
    if side:
        muscle["side"] = side
    if species:
        muscle["species"] = species
    return Muscle(solids=solids, muscle=muscle,
                  frame=dict(frame) if isinstance(frame, dict) else
                  {"description": frame or "the source mesh's frame (mm), unchanged"},
                  provenance=prov, links=list(links))


def reconstruction_muscle(rec: Reconstruction, *, source_path, name: str, side: str | None = None,
                          species: str | None = None, license: str | None = None, attribution: str | None = None,
                          frame: str | dict | None = None) -> Muscle:
    """Wrap a reconstruction in a muscle document with provenance (``frame``: words, or a full frame dict)."""
    notes = (f"Reconstructed by myosolid {__version__} from axial contours every "
             f"{rec.report['parameters']['spacing_mm']:g} mm along {rec.report['parameters']['axis']}.")
    return contour_muscle({"whole": rec.record()}, source_path=source_path, name=name, notes=notes, origin=rec.origin,
                          side=side, species=species, license=license, attribution=attribution, frame=frame)
