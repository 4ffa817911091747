"""Continuous volume sampling functions (CVSF): a point for every (u, v, w), built from real data.

Two constructions, both from the original method:

* :class:`ContourCVSF`, from a stack of axial contours (Visible Human style):
  contours are oriented alike, re-indexed against their neighbour to remove
  twist, resampled by arc length, and joined by quadratic interpolating splines
  around each contour (v, periodic) and through the stack (w); the axis ``a(w)``
  interpolates one point per contour (its centroid, moved towards the deepest point
  of the contour's kernel where the centroid does not see the whole contour: see
  :class:`ContourCVSF`), and ``s(u, v, w) = (1 - u) a(w) + u l(v, w)``.
* :class:`BundleCVSF`, from digitised fibre bundles (dissection style): profile
  curves through the bundles' start points and end points, parameterised so that
  one v gives both ends of one bundle, an axis between their centroids, and
  ``s(u, v, w) = (1 - u) axis(w) + u [(1 - w) cap1(v) + w cap2(v)]``.

A CVSF is a callable ``cvsf(params) -> points`` for params of shape (N, 3).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._basis import BSplineBasis, uniform_knots
from ._errors import ParameterError, ReconstructionError, ShapeError
from ._surfaces import BSplineCurve, BSplineSurface
from ._typing import ArrayLike, FloatArray

if TYPE_CHECKING:
    from ._solid import BSplineSolid

HARMONIC_LATTICE = 24       # the harmonic map's interior lattice: perimeter / (8 x this) apart

__all__ = ["ContourCVSF", "BundleCVSF", "TractCVSF", "Bundle", "read_bundles", "interpolating_curve_basis"]


def polygon_centroid_normal(loop: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Area centroid, unit normal (Newell) and area of a closed planar polygon in 3-D."""
    p, q = loop, np.roll(loop, -1, axis=0)
    n = 0.5 * np.cross(p, q).sum(axis=0)
    area = float(np.linalg.norm(n))
    if area <= 0:
        raise ReconstructionError("a contour encloses no area", code="CONTOUR_DEGENERATE")
    normal = n / area
    ref = loop.mean(axis=0)
    tri = np.cross(p - ref, q - ref) @ normal * 0.5  # signed fan areas
    cen = ((p + q + ref) / 3.0 * tri[:, None]).sum(axis=0) / tri.sum()
    return cen, normal, area


def _resample_closed(loop: FloatArray, fractions: FloatArray, start: float = 0.0) -> FloatArray:
    """Points at arc-length fractions (of the perimeter) after ``start`` along a closed polyline."""
    pts = np.vstack([loop, loop[:1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    target = ((start + np.asarray(fractions)) % 1.0) * total
    return np.stack([np.interp(target, s, pts[:, d]) for d in range(3)], axis=-1)


def _arc_map(aligned: FloatArray, strength: float):
    """The map v -> arc-length fraction shared by a stack of aligned dense rings (K, F, 3).

    ``strength`` 0 is arc length. Otherwise the ring points follow the density
    ``(1 - strength) + strength * g / mean(g)``, ``g`` the square root of the curvature (turning per unit
    length) averaged over the stack and smoothed over 1/32 of the perimeter: equal interpolation error
    per interval for a cubic, where plain arc length leaves it all at the bends.
    """
    if strength <= 0:
        return lambda v: np.asarray(v, dtype=np.float64) % 1.0
    k, f = aligned.shape[:2]
    d = np.roll(aligned, -1, axis=1) - aligned
    length = np.linalg.norm(d, axis=2)
    t = d / np.maximum(length[..., None], 1e-300)
    turn = np.arccos(np.clip(np.einsum("kfd,kfd->kf", t, np.roll(t, 1, axis=1)), -1.0, 1.0))
    kappa = turn / np.maximum(0.5 * (length + np.roll(length, 1, axis=1)), 1e-300)
    g = np.sqrt(kappa * length.sum(axis=1, keepdims=True)).mean(axis=0)   # scale-free per ring, then averaged
    width = max(1, f // 32)
    kern = np.exp(-0.5 * (np.arange(-3 * width, 3 * width + 1) / width) ** 2)
    g = np.convolve(np.concatenate([g[-3 * width:], g, g[:3 * width]]), kern / kern.sum(), mode="valid")
    rho = (1.0 - strength) + strength * g / g.mean()
    cdf = np.concatenate([[0.0], np.cumsum(rho)])
    cdf /= cdf[-1]
    s = np.arange(f + 1) / f

    def arc(v):
        return np.interp(np.asarray(v, dtype=np.float64) % 1.0, cdf, s)
    return arc


def _kernel_point(ring: FloatArray, centroid: FloatArray, normal: FloatArray,
                  keep: float = 0.5) -> tuple[FloatArray, float]:
    """A point from which a closed planar ring is star-shaped, as near its centroid as a safe margin allows.

    The kernel of a polygon (the points that see all of it) is an intersection of
    half-planes, one per edge; the point deepest inside it solves a small linear
    programme. The returned point lies on the segment from the centroid to that
    deepest point, as close to the centroid as keeps half the deepest margin.
    Returns the point and its margin relative to the ring's size (negative when
    no point sees the whole ring).
    """
    from scipy.optimize import linprog

    ex = ring[0] - centroid
    ex -= (ex @ normal) * normal
    ex /= np.linalg.norm(ex)
    ey = np.cross(normal, ex)
    p = np.stack([(ring - centroid) @ ex, (ring - centroid) @ ey], -1)
    e = np.roll(p, -1, axis=0) - p
    n = np.stack([-e[:, 1], e[:, 0]], -1)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-300
    off = (n * p).sum(axis=1)
    size = float(np.ptp(p, axis=0).max()) or 1.0
    res = linprog([0.0, 0.0, -1.0], A_ub=np.c_[-n, np.ones(len(n))], b_ub=-off,
                  bounds=[(None, None), (None, None), (None, size)], method="highs")
    if not res.success:
        return centroid, -np.inf
    deep, t = res.x[:2], float(res.x[2])

    def margin(x):
        return float(np.min(n @ x - off))

    if t <= 0:
        x = deep  # no point sees the whole ring: the least-bad one
    elif margin(np.zeros(2)) >= keep * t:
        x = np.zeros(2)
    else:
        lo, hi = 0.0, 1.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if margin(mid * deep) >= keep * t:
                hi = mid
            else:
                lo = mid
        x = hi * deep
    return centroid + x[0] * ex + x[1] * ey, margin(x) / size


def _inside_polygon(q: FloatArray, poly: FloatArray) -> np.ndarray:
    """Even-odd test of points q (N, 2) against a closed polygon (M, 2)."""
    from ._kernels import polygon_parity
    out = np.zeros(len(q), dtype=np.bool_)
    polygon_parity(np.ascontiguousarray(q, dtype=np.float64), np.ascontiguousarray(poly, dtype=np.float64), out)
    return out


def harmonic_disk_map(ring: FloatArray, normal: FloatArray, u: FloatArray, v: FloatArray, *,
                      spacing: float | None = None) -> FloatArray:
    """Points of a planar closed ring's interior at polar parameters, by a discrete harmonic map.

    The ring's interior is triangulated and mapped onto the unit disk by a Tutte
    (uniform-weight harmonic) embedding, boundary point m going to angle
    ``2 pi m / M``; Tutte's theorem makes that map one-to-one, so its inverse,
    evaluated at ``u (cos 2 pi v, sin 2 pi v)``, gives interior points that never
    fold, for any simple contour (crescents included). ``u = 0`` is one point.
    The interior points lie on a triangular lattice ``spacing`` mm apart (default
    the ring's mean edge; a coarser one keeps the cost linear in a dense ring).

    Returns an array of shape (len(u), len(v), 3).
    """
    import scipy.sparse
    import scipy.sparse.linalg
    from scipy.spatial import Delaunay

    m = ring.shape[0]
    c = ring.mean(axis=0)
    ex = ring[0] - c
    ex -= (ex @ normal) * normal
    ex /= np.linalg.norm(ex)
    ey = np.cross(normal, ex)
    p = np.stack([(ring - c) @ ex, (ring - c) @ ey], -1)
    if loop_orientation(p) < 0:
        raise ReconstructionError("internal: ring orientation", code="CONTOUR_DEGENERATE")
    h = np.mean(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1))
    h = max(h, spacing or 0.0)
    lo, hi = p.min(axis=0), p.max(axis=0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + h, h), np.arange(lo[1], hi[1] + h, h * np.sqrt(3) / 2))
    gx = gx + (np.arange(gx.shape[0]) % 2)[:, None] * h / 2  # a triangular lattice
    cand = np.stack([gx.ravel(), gy.ravel()], -1)
    inside = _inside_polygon(cand, p)
    cand = cand[inside]
    # keep interior points away from the boundary (no slivers)
    from scipy.spatial import cKDTree
    dist, _ = cKDTree(p).query(cand)
    cand = cand[dist > 0.6 * h]
    pts = np.vstack([p, cand])
    tri = Delaunay(pts).simplices
    cen = pts[tri].mean(axis=1)
    tri = tri[_inside_polygon(cen, p)]
    n = len(pts)
    # uniform-weight graph Laplacian over the triangulation's edges
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    adj = scipy.sparse.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                                  shape=(n, n)).tocsr()
    deg = np.asarray(adj.sum(axis=1)).ravel()
    lap = scipy.sparse.diags(deg) - adj
    theta = 2 * np.pi * np.arange(m) / m
    disk = np.zeros((n, 2))
    disk[:m] = np.stack([np.cos(theta), np.sin(theta)], -1)
    interior = np.arange(m, n)
    if interior.size:
        a_ii = lap[interior][:, interior].tocsc()
        rhs = -(lap[interior][:, :m] @ disk[:m])
        disk[interior] = np.column_stack([scipy.sparse.linalg.spsolve(a_ii, rhs[:, k]) for k in range(2)])
    # invert: locate each disk point in the image triangulation, barycentric back to the plane
    uu, vv = np.meshgrid(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64), indexing="ij")
    q = np.stack([uu * np.cos(2 * np.pi * vv), uu * np.sin(2 * np.pi * vv)], -1).reshape(-1, 2)
    q *= 1.0 - 1e-12  # the boundary itself: just inside the polygonal disk
    dt = disk[tri]
    tree = cKDTree(dt.mean(axis=1))
    out = np.full((len(q), 2), np.nan)
    todo = np.arange(len(q))
    # points clearly outside the polygonal disk (its edges are chords) are in no triangle: straight to the rim rule
    ang = np.arctan2(q[:, 1], q[:, 0]) % (2 * np.pi)
    mid = (np.floor(ang / (2 * np.pi / m)) + 0.5) * (2 * np.pi / m)
    outside = np.hypot(q[:, 0], q[:, 1]) * np.cos(ang - mid) > np.cos(np.pi / m) * (1.0 + 1e-6)
    rim = todo[outside]
    todo = todo[~outside]
    k = 8
    while todo.size and k <= len(tri):
        _, idx = tree.query(q[todo], k=min(k, len(tri)))
        idx = np.atleast_2d(idx)
        a, b, cc = dt[idx, 0], dt[idx, 1], dt[idx, 2]
        v0, v1, v2 = b - a, cc - a, q[todo][:, None] - a
        den = v0[..., 0] * v1[..., 1] - v0[..., 1] * v1[..., 0]
        l1 = (v2[..., 0] * v1[..., 1] - v2[..., 1] * v1[..., 0]) / den
        l2 = (v0[..., 0] * v2[..., 1] - v0[..., 1] * v2[..., 0]) / den
        l0 = 1 - l1 - l2
        score = np.minimum(np.minimum(l0, l1), l2)
        j = np.argmax(score, axis=1)
        r = np.arange(len(todo))
        ok = score[r, j] >= -1e-9
        t = idx[r, j]
        bary = np.stack([l0[r, j], l1[r, j], l2[r, j]], -1)
        out[todo[ok]] = np.einsum("nk,nkd->nd", bary[ok], pts[tri[t[ok]]])
        todo = todo[~ok]
        k *= 4
    todo = np.concatenate([rim, todo])
    if todo.size:  # points outside the polygonal disk (numerically on its rim): the nearest boundary point
        ang = np.arctan2(q[todo, 1], q[todo, 0]) % (2 * np.pi) / (2 * np.pi) * m
        out[todo] = p[np.rint(ang).astype(int) % m]
    xyz = c + out[:, :1] * ex + out[:, 1:] * ey
    return xyz.reshape(len(u), len(v), 3)


def loop_orientation(p: FloatArray) -> float:
    """Twice the signed area of a 2-D loop (positive counter-clockwise)."""
    return float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def interpolating_curve_basis(params: FloatArray, degree: int) -> BSplineBasis:
    """Clamped basis whose collocation at sorted ``params`` (first 0, last 1) is well posed (knot averaging)."""
    n, p = params.size, degree
    inner = [params[j:j + p].mean() for j in range(1, n - p)]
    knots = np.concatenate([[0.0] * (p + 1), inner, [1.0] * (p + 1)])
    return BSplineBasis(p, knots, axis="w")


class ContourCVSF:
    """CVSF from a stack of closed axial contours.

    Parameters
    ----------
    contours : sequence of ndarray, shape (M_i, 3)
        Closed planar loops in stack order (first point not repeated), mm.
    ring_points : int, default 96
        Points per contour after arc-length resampling (the v resolution of the CVSF).
    degree : int, default 2
        Degree of the interpolating splines in v and w (the method uses 2).

    Notes
    -----
    *Orientation*: every contour is turned counter-clockwise about the stack
    direction (first to last centroid), so (u, v, w) is right-handed.
    *Axis*: the contour centroids, except where a centroid does not see its whole
    contour (a crescent-shaped section): there the linear radial blend would fold
    (det J < 0), so the axis point moves towards the deepest point of the
    contour's kernel, just far enough to keep half the kernel's depth
    (``axis="centroid"`` keeps the centroids). ``star_margins`` records, per
    contour, how deep inside its kernel the axis point is (negative: no point
    sees the whole contour, and the solid will fold there).
    *Radial map*: ``radial="linear"`` is the method's blend
    ``(1 - u) a(w) + u l(v, w)``. A contour that no interior point sees whole
    (a crescent) would make it fold, so ``"auto"`` (default) switches, for the
    whole stack, to ``"harmonic"``: each contour's interior is the inverse of a
    Tutte (harmonic) map onto the unit disk, polar (u, v) on the disk, which
    cannot fold; the maps are interpolated through the stack like the contours.
    The maps are built at ``interior_points`` points a ring (their cost grows with
    the square of it) and their rim is moved onto the lateral surface, the
    difference blended in linearly in u, so the lateral surface (u = 1) is the
    same either way, at the full ``ring_points`` resolution. ``harmonic_cache`` (a
    dict) keeps the maps by ring, for a caller that rebuilds the CVSF with a few
    contours added (passing the first build's ``arc_of_v`` too, so that the other
    rings stay as they were).
    *w*: each contour's height along the first-to-last centroid direction, or
    ``w_params`` where given (a slice stack passes its plane heights, so that the
    iso-w surfaces are exactly its planes however the centroids wander).
    *Ring spacing*: ``curvature_spacing`` 0 places the ring points by arc length
    (the method); between 0 and 1 it moves them towards the contours' bends, by
    one map ``arc_of_v`` shared by the whole stack (see :func:`_arc_map`).
    *Twist*: each contour's start point is the cyclic shift that best matches the
    previous contour (least squares after removing the centroid offset); the
    first contour starts where it meets the ray from its centroid along the
    reference direction (the frame axis most perpendicular to the stack).
    *End caps*: the CVSF spans exactly the first to the last contour; its faces
    w = 0 and w = 1 are the flat fans from the axis to those contours. What lies
    beyond (a muscle's tips) is left out, so the end contours should sit close to
    the ends (``slice_mesh`` puts them 0.5 mm inside by default).
    """

    def __init__(self, contours, *, ring_points: int = 96, degree: int = 2, axis: str = "kernel",
                 kernel_keep: float = 0.5, radial: str = "auto", radial_points: int = 9,
                 interior_points: int = 24, curvature_spacing: float = 0.0,
                 harmonic_cache: dict | None = None, arc_of_v=None, w_params=None) -> None:
        if axis not in ("kernel", "centroid"):
            raise ParameterError(f"axis: got {axis!r}; need 'kernel' or 'centroid'")
        if radial not in ("auto", "linear", "harmonic"):
            raise ParameterError(f"radial: got {radial!r}; need 'auto', 'linear' or 'harmonic'")
        if len(contours) < 3:
            raise ReconstructionError(f"got {len(contours)} contours; need at least 3", code="CONTOUR_TOO_FEW")
        if ring_points < 3 * degree + 3:
            raise ParameterError(f"ring_points: got {ring_points}; need at least {3 * degree + 3}")
        if not (np.isfinite(curvature_spacing) and 0.0 <= curvature_spacing <= 1.0):
            raise ParameterError(f"curvature_spacing: got {curvature_spacing}; need a share from 0 to 1")
        loops = []
        for i, c in enumerate(contours):
            c = np.asarray(c, dtype=np.float64)
            if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] < 3:
                raise ShapeError(f"contour {i}: got shape {c.shape}; need (M, 3) with M >= 3")
            if not np.all(np.isfinite(c)):
                raise ShapeError(f"contour {i}: non-finite coordinates")
            if np.allclose(c[0], c[-1]):
                c = c[:-1]
            loops.append(c)
        info = [polygon_centroid_normal(c) for c in loops]
        cents = np.array([i[0] for i in info])
        direction = cents[-1] - cents[0]
        if np.linalg.norm(direction) == 0:
            raise ReconstructionError("the first and last contours share a centroid; need a stack",
                                      code="CONTOUR_DEGENERATE")
        direction /= np.linalg.norm(direction)
        for k, (c, (_, n, _)) in enumerate(zip(loops, info, strict=True)):
            if n @ direction < 0:
                loops[k] = c[::-1]
        self.direction = direction
        self.ring_points = int(ring_points)
        self.degree = int(degree)
        bv = BSplineBasis(degree, uniform_knots(ring_points, degree, periodic=True), periodic=True, axis="v")
        self._frac = bv.maxima()  # resampled point j sits at the maximum of basis function j
        fine = 8 * ring_points
        ffrac = np.arange(fine) / fine
        ref_axis = np.eye(3)[int(np.argmin(np.abs(direction)))]
        ref_axis = ref_axis - (ref_axis @ direction) * direction
        starts, aligned = [], []
        prev = None
        for k, c in enumerate(loops):
            dense = _resample_closed(c, ffrac)
            cen = cents[k]
            if prev is None:
                start = int(np.argmax((dense - cen) @ ref_axis / (np.linalg.norm(dense - cen, axis=1) + 1e-300)))
            else:
                # least squares over cyclic shifts = the largest circular cross-correlation (by FFT)
                rel, prel = dense - cen, prev - cents[k - 1]
                corr = np.fft.ifft(np.fft.fft(rel, axis=0) * np.conj(np.fft.fft(prel, axis=0)), axis=0).real
                start = int(np.argmax(corr.sum(axis=1)))
            prev = np.roll(dense, -start, axis=0)
            starts.append(start / fine)
            aligned.append(prev)
        # v -> arc-length fraction: the identity (the method's arc length), or one map for the whole stack
        # that puts more ring points where the contours bend (the same map on every contour keeps the
        # correspondence between contours that arc length gives)
        self.ring_spacing = float(curvature_spacing)
        self.arc_of_v = arc_of_v or _arc_map(np.array(aligned), self.ring_spacing)
        rings = [_resample_closed(c, self.arc_of_v(self._frac), start=st) for c, st in zip(loops, starts, strict=True)]
        self.rings = np.array(rings)                       # (K, M, 3)
        self.centroids = cents
        # w of each contour: its height along the stack direction (for parallel slices, exactly the
        # slice height), so iso-w sections of the solid stay planar and dz/dw > 0 everywhere.
        if w_params is not None:   # given (parallel slices: their heights), so iso-w surfaces are the planes
            height = np.asarray(w_params, dtype=np.float64)
            if height.shape != (len(loops),) or not np.all(np.isfinite(height)) or height[0] != 0.0 \
                    or height[-1] != 1.0:
                raise ParameterError(f"w_params: need {len(loops)} finite values from 0 to 1, one per contour")
        else:
            height = (cents - cents[0]) @ direction
        if np.any(np.diff(height) <= 0):
            raise ReconstructionError("contours are not ordered along the stack direction", code="CONTOUR_ORDER")
        self.w_params = height / height[-1]
        bw = interpolating_curve_basis(self.w_params, degree)
        nw = bw.dense(self.w_params)
        nv = bv.dense(self._frac)
        # l(v, w): interpolate around each contour, then through the stack.
        around = np.linalg.solve(nv, self.rings.transpose(1, 0, 2).reshape(ring_points, -1))
        around = around.reshape(ring_points, len(loops), 3)
        net = np.linalg.solve(nw, around.transpose(1, 0, 2).reshape(len(loops), -1)).reshape(len(loops),
                                                                                        ring_points, 3)
        self.lateral = BSplineSurface((bv, bw), net.transpose(1, 0, 2))
        # The axis point of each contour: its centroid, moved towards the inside of the kernel of the
        # interpolated ring (evaluated densely: the spline between resampled points counts, not only
        # the points) when the centroid does not see the whole ring, where the linear radial blend
        # would fold (det J < 0).
        dense_v = np.arange(8 * ring_points) / (8 * ring_points)
        # (the surface at w_k is ring k's own periodic interpolant: evaluated from it alone, a ring does not
        # change when other contours are added, and its harmonic map can be kept)
        dense_rings = np.einsum("vj,jkd->kvd", bv.dense(dense_v), around)
        centres, margins = [], []
        for ring, c, (_, nrm, _) in zip(dense_rings, cents, info, strict=True):
            nrm = nrm if nrm @ direction >= 0 else -nrm
            if axis == "centroid":
                centres.append(c)
                margins.append(np.nan)
            else:
                q, m = _kernel_point(ring, c, nrm, kernel_keep)
                centres.append(q)
                margins.append(m)
        self.axis_points = np.array(centres)
        self.star_margins = np.array(margins)
        self.axis = BSplineCurve(bw, np.linalg.solve(nw, self.axis_points))
        if radial == "auto":
            radial = "linear" if axis == "centroid" or np.all(self.star_margins > 0) else "harmonic"
        self.radial = radial
        self.volume_map: BSplineSolid | None = None
        if radial == "harmonic":
            self._build_harmonic(dense_rings, [i[1] for i in info], direction, bw, nw, int(radial_points),
                                 min(int(interior_points), ring_points), harmonic_cache)

    def _build_harmonic(self, dense_rings, normals, direction, bw, nw, n_u, n_v, cache=None) -> None:
        """The interior from a harmonic (Tutte) map of every contour onto the disk, interpolated through the stack.

        The map is built at ``n_v`` points a ring (its cost grows with the square of the ring resolution);
        :meth:`__call__` then moves its boundary onto the full-resolution lateral surface, blending the
        difference in linearly from the axis, so ``u = 1`` is the lateral surface exactly.
        """
        from ._solid import BSplineSolid

        bu = BSplineBasis(2, uniform_knots(n_u, 2), axis="u")
        bv = BSplineBasis(self.degree, uniform_knots(n_v, self.degree, periodic=True), periodic=True, axis="v")
        nv = bv.dense(bv.maxima())
        u = bu.maxima()
        v = bv.maxima()
        stride = max(1, dense_rings.shape[1] // (8 * n_v))
        grids = []
        for ring, nrm in zip(dense_rings[:, ::stride], normals, strict=True):
            nrm = nrm if nrm @ direction >= 0 else -nrm
            key = (np.ascontiguousarray(ring).tobytes(), nrm.tobytes(), n_u, n_v)
            if cache is not None and key in cache:
                grids.append(cache[key])
                continue
            perimeter = float(np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1).sum())
            grids.append(harmonic_disk_map(ring, nrm, u, v, spacing=perimeter / (8 * HARMONIC_LATTICE)))
            if cache is not None:
                cache[key] = grids[-1]
        g = np.array(grids)                                     # (K, n_u, n_v, 3)
        nu_ = bu.dense(u)
        x = np.linalg.solve(nu_, g.transpose(1, 0, 2, 3).reshape(n_u, -1)).reshape(n_u, *g.shape[0:1], *g.shape[2:])
        x = x.transpose(0, 2, 1, 3)                             # (n_u, n_v, K, 3)
        x = np.linalg.solve(nv, x.transpose(1, 0, 2, 3).reshape(nv.shape[0], -1)).reshape(
            nv.shape[0], n_u, -1, 3).transpose(1, 0, 2, 3)
        x = np.linalg.solve(nw, x.transpose(2, 0, 1, 3).reshape(nw.shape[0], -1)).reshape(
            nw.shape[0], n_u, nv.shape[0], 3).transpose(1, 2, 0, 3)
        x[0] = x[0].mean(axis=0, keepdims=True)                 # the disk centre: one point per contour
        self.volume_map = BSplineSolid.from_bases((bu, bv, bw), np.ascontiguousarray(x), "cylinder")
        self.axis = self.volume_map.isocurve("w", (0.0, 0.0))

    @property
    def n_contours(self) -> int:
        return self.rings.shape[0]

    def __call__(self, params: ArrayLike) -> FloatArray:
        x = np.asarray(params, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ShapeError(f"params: got shape {x.shape}; need (N, 3)")
        if self.volume_map is not None:
            rim = x.copy()
            rim[:, 0] = 1.0
            return self.volume_map.evaluate(x) + x[:, :1] * (self.lateral.evaluate(x[:, 1:])
                                                             - self.volume_map.evaluate(rim))
        u = x[:, :1]
        return (1.0 - u) * self.axis.evaluate(x[:, 2]) + u * self.lateral.evaluate(x[:, 1:])

    def on_grid(self, u: FloatArray, v: FloatArray, w: FloatArray) -> FloatArray:
        """The CVSF on a tensor grid, shape (len(u), len(v), len(w), 3)."""
        lat = self.lateral.evaluate_grid(v, w)                      # (V, W, 3)
        if self.volume_map is not None:
            u = np.asarray(u, dtype=np.float64)
            rim = self.volume_map.evaluate_grid(np.ones(1), v, w)[0]
            return self.volume_map.evaluate_grid(u, v, w) + u[:, None, None, None] * (lat - rim)[None]
        ax = self.axis.evaluate(w)                                  # (W, 3)
        u = np.asarray(u, dtype=np.float64)[:, None, None, None]
        return (1.0 - u) * ax[None, None] + u * lat[None]


class MirroredCVSF:
    """A contour CVSF seen from its other end: its value at ``(u, 1 - v, 1 - w)``.

    What a reconstruction fitted from one end of its stack gives when the origin (w = 0) is the other end;
    v runs the other way too, so that the map stays right-handed. Everything a :class:`ContourCVSF` exposes
    is here in the mirrored parameters: the lateral surface, the axis and the volume map run the other way
    (their control points permuted, none moved), the rings and the stack's measures are in the new w order
    and v direction, and ``direction`` is that of increasing w. ``base`` is the CVSF it mirrors.
    """

    def __init__(self, base: ContourCVSF) -> None:
        self.base = base
        self.direction = -np.asarray(base.direction)
        self.radial, self.ring_points, self.degree = base.radial, base.ring_points, base.degree
        self.ring_spacing = base.ring_spacing
        self.w_params = 1.0 - base.w_params[::-1]
        self.star_margins = base.star_margins[::-1].copy()
        self.centroids = np.asarray(base.centroids)[::-1].copy()
        self.axis_points = base.axis_points[::-1].copy()
        (bv, ov), (bw, ow) = (b.reversed() for b in base.lateral.bases)
        self.lateral = BSplineSurface((bv, bw), base.lateral.control_points[ov][:, ow])
        ba, oa = base.axis.basis.reversed()
        self.axis = BSplineCurve(ba, base.axis.control_points[oa])
        self.volume_map = None if base.volume_map is None else base.volume_map.reversed((1, 2))[0]
        # ring point j sits at the maximum of the lateral's v function j: mirrored, at that of the reversed one
        self.rings = base.rings[::-1][:, ov].copy()

    def arc_of_v(self, v: ArrayLike) -> FloatArray:
        """The arc-length fraction of the ring point at ``v``, along the mirrored (reversed) ring."""
        return (1.0 - self.base.arc_of_v((1.0 - np.asarray(v, dtype=np.float64)) % 1.0)) % 1.0

    @property
    def n_contours(self) -> int:
        return self.base.n_contours

    def __call__(self, params: ArrayLike) -> FloatArray:
        x = np.array(params, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ShapeError(f"params: got shape {x.shape}; need (N, 3)")
        x[:, 1], x[:, 2] = (1.0 - x[:, 1]) % 1.0, 1.0 - x[:, 2]
        return self.base(x)

    def on_grid(self, u: FloatArray, v: FloatArray, w: FloatArray) -> FloatArray:
        """The CVSF on a tensor grid, shape (len(u), len(v), len(w), 3)."""
        return self.base.on_grid(u, (1.0 - np.asarray(v, dtype=np.float64)) % 1.0,
                                 1.0 - np.asarray(w, dtype=np.float64))


@dataclass
class Bundle:
    """One digitised fibre bundle: its group and its points from origin (start) to insertion (end)."""

    group: str
    points: FloatArray


def read_bundles(path) -> list[Bundle]:
    """Read fibre bundles from CSV or JSON.

    CSV: a header ``bundle,group,index,x,y,z`` and one row per point; ``index``
    orders a bundle's points from its start (origin) to its end (insertion).
    JSON: ``{"bundles": [{"group": "posterior", "points": [[x, y, z], ...]}, ...]}``.
    Units mm.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ReconstructionError(f"{path}: cannot read ({exc.strerror})", code="BUNDLES_UNREADABLE") from None
    if p.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
            return [Bundle(str(b.get("group", "whole")), np.asarray(b["points"], dtype=np.float64))
                    for b in doc["bundles"]]
        except (ValueError, KeyError, TypeError) as exc:
            raise ReconstructionError(f"{path}: not a bundle JSON document ({exc})", code="BUNDLES_INVALID") from None
    rows: dict[str, list] = {}
    groups: dict[str, str] = {}
    reader = csv.DictReader(text.splitlines())
    need = {"bundle", "group", "index", "x", "y", "z"}
    if not reader.fieldnames or not need <= set(reader.fieldnames):
        raise ReconstructionError(f"{path}: need the CSV header {','.join(sorted(need))}", code="BUNDLES_INVALID")
    for line, r in enumerate(reader, start=2):
        try:
            rows.setdefault(r["bundle"], []).append((int(r["index"]), float(r["x"]), float(r["y"]), float(r["z"])))
        except ValueError:
            raise ReconstructionError(f"{path}: line {line}: index and coordinates must be numbers",
                                      code="BUNDLES_INVALID") from None
        groups[r["bundle"]] = r["group"]
    out = []
    for b, pts in rows.items():
        pts.sort()
        out.append(Bundle(groups[b], np.array([q[1:] for q in pts])))
    return out


class BundleCVSF:
    """CVSF from fibre bundles on the outer surface (profile curves through their end points).

    For bundles at any depth, with intermediate points, use :class:`TractCVSF` (``reconstruct --bundles``).

    Parameters
    ----------
    starts, ends : ndarray, shape (B, 3)
        Start (origin) and end (insertion) point of each bundle, mm.
    degree : int, default 3
        Degree of the periodic profile curves.

    Notes
    -----
    Bundles are ordered by the angle of their start point around the axis from
    the start centroid to the end centroid (counter-clockwise about it) and given
    uniform parameters ``v_b``, the maxima of a uniform periodic basis, so the
    same ``v_b`` gives both ends of bundle b on the two profile curves and the
    CVSF's fibre through ``(u = 1, v_b)`` is exactly that bundle's chord.
    """

    def __init__(self, starts: ArrayLike, ends: ArrayLike, *, degree: int = 3) -> None:
        s = np.asarray(starts, dtype=np.float64)
        e = np.asarray(ends, dtype=np.float64)
        if s.shape != e.shape or s.ndim != 2 or s.shape[1] != 3:
            raise ShapeError(f"bundle ends: got {s.shape} and {e.shape}; need two (B, 3) arrays")
        if s.shape[0] < degree + 2:
            raise ReconstructionError(f"got {s.shape[0]} bundles; need at least {degree + 2}",
                                      code="BUNDLES_TOO_FEW")
        c1, c2 = s.mean(axis=0), e.mean(axis=0)
        d = c2 - c1
        if np.linalg.norm(d) == 0:
            raise ReconstructionError("bundle starts and ends share a centroid", code="BUNDLES_DEGENERATE")
        d /= np.linalg.norm(d)
        ref = np.eye(3)[int(np.argmin(np.abs(d)))]
        ex = ref - (ref @ d) * d
        ex /= np.linalg.norm(ex)
        ey = np.cross(d, ex)
        ang = np.arctan2((s - c1) @ ey, (s - c1) @ ex)
        order = np.argsort(ang)
        self.order = order
        bv = BSplineBasis(degree, uniform_knots(s.shape[0], degree, periodic=True), periodic=True, axis="v")
        self.v_params = np.empty(s.shape[0])
        self.v_params[order] = bv.maxima()
        nv = bv.dense(bv.maxima())
        self.cap1 = BSplineCurve(bv, np.linalg.solve(nv, s[order]))
        self.cap2 = BSplineCurve(bv, np.linalg.solve(nv, e[order]))
        self.start_centroid, self.end_centroid = c1, c2
        # the radial blend spans a profile only if the profile winds once around its centroid with the angle
        # always increasing (star-shaped): bundles at several depths break that and the solid folds
        vv = np.linspace(0.0, 1.0, 16 * s.shape[0], endpoint=False)
        for name, pts, c in (("start", s, c1), ("end", e, c2)):
            r = np.linalg.norm((pts - c) - np.outer((pts - c) @ d, d), axis=1)[order]
            dip = r / np.maximum(np.roll(r, 1), np.roll(r, -1))   # against the nearer of its two neighbours
            if np.any(dip < 0.75):
                k = int(np.argmin(dip))
                raise ReconstructionError(
                    f"the bundles' {name} points are not all on the muscle's outer surface: bundle {int(order[k])} "
                    f"lies at {100 * dip[k]:.0f} % of the radius of both its neighbours (inside them), and a profile "
                    "curve through it would cut into the muscle; BundleCVSF takes outer bundles only (the paper's "
                    "profile curves): for bundles at several depths, sweep them into a fibre-aligned solid "
                    "(myosolid reconstruct MESH --bundles FILE, or TractCVSF)", code="BUNDLES_NOT_OUTER")
        for name, curve, c in (("start", self.cap1, c1), ("end", self.cap2, c2)):
            q = curve.evaluate(vv) - c
            turn = np.diff(np.unwrap(np.append(np.arctan2(q @ ey, q @ ex), np.arctan2(q[0] @ ey, q[0] @ ex))))
            if np.any(turn <= 0):
                k = int(np.argmin(turn)) // 16
                raise ReconstructionError(
                    f"the bundles' {name} points are not all on the muscle's outer surface: the {name} profile "
                    f"turns back near bundle {int(order[k])} (a bundle lies inside the others), and the radial blend "
                    "from the axis would fold the solid; BundleCVSF takes outer bundles only (the paper's "
                    "profile curves): for bundles at several depths, sweep them into a fibre-aligned solid "
                    "(myosolid reconstruct MESH --bundles FILE, or TractCVSF)", code="BUNDLES_NOT_OUTER")

    def __call__(self, params: ArrayLike) -> FloatArray:
        x = np.asarray(params, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ShapeError(f"params: got shape {x.shape}; need (N, 3)")
        u, v, w = x[:, :1], x[:, 1], x[:, 2:]
        axis = (1.0 - w) * self.start_centroid + w * self.end_centroid
        prof = (1.0 - w) * self.cap1.evaluate(v) + w * self.cap2.evaluate(v)
        return (1.0 - u) * axis + u * prof

    def on_grid(self, u: FloatArray, v: FloatArray, w: FloatArray) -> FloatArray:
        g = np.stack(np.meshgrid(u, v, w, indexing="ij"), -1)
        return self(g.reshape(-1, 3)).reshape(*g.shape)

    @classmethod
    def from_bundles(cls, bundles: list[Bundle], **kw) -> BundleCVSF:
        starts = np.array([b.points[0] for b in bundles])
        ends = np.array([b.points[-1] for b in bundles])
        return cls(starts, ends, **kw)


def _coons(bottom, top, left, right, u, v):
    """Coons patch of four boundary curves (callables of one parameter to (N, 2)) at (u, v) (each (N,))."""
    u1, v1 = u[:, None], v[:, None]
    p00, p10, p01, p11 = bottom(np.zeros(1)), bottom(np.ones(1)), top(np.zeros(1)), top(np.ones(1))
    return ((1 - v1) * bottom(u) + v1 * top(u) + (1 - u1) * left(v) + u1 * right(v)
            - ((1 - u1) * (1 - v1) * p00 + u1 * (1 - v1) * p10 + (1 - u1) * v1 * p01 + u1 * v1 * p11))


def _unrolled(xy: FloatArray, k: int = 10) -> FloatArray:
    """2-D points re-embedded by their geodesic distances (Isomap: a k-nearest-neighbour graph, shortest paths,
    classical scaling), oriented like the input. A crescent of points unrolls into a strip, so a square chart
    can cover it; a convex patch comes back nearly as it was. The input is returned where the graph is not
    connected."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components, shortest_path
    from scipy.spatial import cKDTree

    n = len(xy)
    k = min(k, n - 1)
    dist, idx = cKDTree(xy).query(xy, k=k + 1)
    g = csr_matrix((dist[:, 1:].ravel(), (np.repeat(np.arange(n), k), idx[:, 1:].ravel())), shape=(n, n))
    g = g.maximum(g.T)
    if connected_components(g, directed=False)[0] != 1:
        return xy
    d2 = shortest_path(g, directed=False) ** 2
    j = np.eye(n) - 1.0 / n
    b = -0.5 * j @ d2 @ j
    val, vec = np.linalg.eigh(b)
    emb = vec[:, -2:][:, ::-1] * np.sqrt(np.maximum(val[-2:][::-1], 0.0))
    # orient like the input: the least-squares linear map from the embedding to it keeps the sign of its det
    a, *_ = np.linalg.lstsq(np.column_stack([emb, np.ones(n)]), xy, rcond=None)
    m = a[:2]
    emb = emb @ m / np.sqrt(abs(np.linalg.det(m))) if np.linalg.det(m) > 0 else emb * [1.0, -1.0]
    return emb


class TractCVSF:
    """Box CVSF swept through fibre tracts: w along the tracts from origin to insertion.

    The paper's profile-curve CVSF (eq. 3) generalised to many profile curves and
    to their interior points: each tract ``T_b`` (oriented origin to insertion,
    ends on the attachment surfaces) is a profile curve, parameterised by
    normalised arc length ``w``; each is placed at a point ``c_b`` of a 2-D chart
    of the cross-section (its mid point, projected along the mean fibre
    direction onto the two principal axes of the mid points, whitened); and

    ``s(u, v, w) = T(q(u, v), w)``,

    where ``T(c, w)`` is a smoothing thin-plate spline through ``(c_b, T_b(w))``
    (every ``w`` at once; its smoothing chosen by cross-validation over held-out
    tracts, so noise is averaged and exact data are interpolated) and ``q`` maps
    the unit square onto the tracts' region of the chart: a Coons patch of four
    boundary arcs of the region's star-shaped outline (angular bins, smoothed),
    between corners at 45, 135, 225 and 315 degrees, each arc blended towards
    its chord near its ends by the least amount (:attr:`blend`) that keeps the
    patch's Jacobian positive (a smooth outline has no corners of its own).

    Parameters
    ----------
    lines : sequence of ndarray (n_b, 3)
        Tracts from origin to insertion, mm; at least 8.
    samples : int
        Points per tract (uniform in arc length).
    smoothing : float, optional
        The thin-plate smoothing; default chosen by 5-fold cross-validation.
    outline_length : float
        Tracts shorter than this share of the median length shape the sweep but not the chart's outline.
    blend : float, optional
        Blend of the chart's sides towards straight chords, 0 to 2 (up to 1 at the corners only; default: the
        least that keeps the chart unfolded).

    Attributes
    ----------
    inflate : float
        Mean growth of the outline beyond the farthest tracts (1 as built; set where the chart is grown
        towards a muscle, :func:`myosolid._fibre_solids` ``_grown``).
    """

    def __init__(self, lines, *, samples: int = 33, smoothing: float | None = None,
                 blend: float | None = None, outline_length: float = 0.4, seed: int = 0) -> None:
        from scipy.interpolate import RBFInterpolator

        from ._tracts import resample_polyline

        lines = [np.asarray(x, dtype=np.float64) for x in lines]
        if len(lines) < 8:
            raise ReconstructionError(f"got {len(lines)} tracts; a fibre-aligned solid needs at least 8",
                                      code="TRACTS_TOO_FEW")
        self.samples = int(samples)
        self.inflate = 1.0
        prof = np.stack([resample_polyline(x, self.samples) for x in lines])       # (B, S, 3)
        chords = prof[:, -1] - prof[:, 0]
        d = (chords / np.linalg.norm(chords, axis=1, keepdims=True)).mean(axis=0)
        d /= np.linalg.norm(d)
        mid = prof[:, self.samples // 2]
        c0 = mid.mean(axis=0)
        flat = (mid - c0) - np.outer((mid - c0) @ d, d)
        _, sv, vt = np.linalg.svd(flat, full_matrices=False)
        if sv[1] <= 1e-9 * max(sv[0], 1e-300):
            raise ReconstructionError("the tracts' mid points lie on one line across the fibres: no cross-section "
                                      "to span", code="TRACTS_DEGENERATE")
        e1, e2 = vt[0], vt[1]
        if np.cross(e1, e2) @ d < 0:
            e2 = -e2
        plane = np.column_stack([flat @ e1, flat @ e2])
        plane = _unrolled(plane)
        scale = plane.std(axis=0)
        chart = plane / scale
        centre = chart.mean(axis=0)
        self.direction, self.centre3, self.axes, self.scale = d, c0, np.stack([e1, e2]), scale
        self.chart = chart
        # star-shaped outline r(theta) about the chart centre: the farthest tract per angular bin, smoothed
        # the outline from tracts of at least ``outline_length`` of the median length: where origin and insertion
        # surfaces meet (a pennate muscle's tips) fibres shrink to nothing, and a box reaching there would fold
        lengths = np.linalg.norm(np.diff(prof, axis=1), axis=2).sum(axis=1)
        rel = chart[lengths >= outline_length * np.median(lengths)] - centre
        ang = np.arctan2(rel[:, 1], rel[:, 0])
        rad = np.linalg.norm(rel, axis=1)
        nb = int(np.clip(len(rel) // 6, 8, 48))
        bins = ((ang + np.pi) / (2 * np.pi) * nb).astype(int) % nb
        rb = np.zeros(nb)
        for k in range(nb):
            sel = rad[bins == k]
            rb[k] = sel.max() if sel.size else 0.0
        if np.any(rb == 0):
            good = np.flatnonzero(rb > 0)
            rb = np.interp(np.arange(nb), good, rb[good], period=nb)
        harm = np.fft.rfft(rb)
        harm[6:] = 0.0
        # the smooth outline, pushed out to every bin's farthest tract, then averaged over neighbouring bins
        rb = np.maximum(np.maximum(np.fft.irfft(harm, nb), rb), 0.25 * rb.max())
        rb = (np.roll(rb, 1) + rb + np.roll(rb, -1)) / 3.0
        self._centre = centre
        self._fixed_blend = blend
        self._set_outline(-np.pi + (np.arange(nb) + 0.5) * 2 * np.pi / nb, rb)
        # the tracts' positions through the cross-section: a smoothing thin-plate spline, every w at once
        vals = prof.reshape(len(prof), -1)
        if smoothing is None:
            smoothing = self._cross_validate(chart, prof, seed)
        self.smoothing = float(smoothing)
        try:
            self._rbf = RBFInterpolator(chart, vals, kernel="thin_plate_spline", smoothing=self.smoothing, degree=1)
        except np.linalg.LinAlgError:
            raise ReconstructionError("the tracts give a singular sweep (tracts at one place across the fibres, "
                                      "e.g. duplicates, with no smoothing); give a smoothing > 0",
                                      code="TRACTS_DEGENERATE") from None
        self._w = np.linspace(0.0, 1.0, self.samples)
        self.profiles = prof

    def _set_outline(self, theta_b, rb) -> None:
        centre = self._centre
        self._outline = (theta_b, rb)

        def outline(theta):
            return np.interp(np.mod(theta + np.pi, 2 * np.pi) - np.pi, theta_b, rb, period=2 * np.pi)

        least = self._corner_blend(outline, centre)
        self.blend = least if self._fixed_blend is None else max(float(self._fixed_blend), least)
        q = np.pi / 4
        self._sides = tuple(self._side(outline, centre, t0, t1, self.blend)
                            for t0, t1 in ((-3 * q, -q), (3 * q, q), (-3 * q, -5 * q), (-q, q)))  # b, t, l, r

    @property
    def outline(self) -> tuple[FloatArray, FloatArray]:
        """The chart's outline: bin angles and radii about :attr:`chart_centre` (whitened chart units)."""
        return self._outline

    def with_outline(self, radii) -> TractCVSF:
        """The same sweep over another outline (radii per bin of :attr:`outline`), e.g. grown to the muscle."""
        import copy

        out = copy.copy(self)
        out._set_outline(self._outline[0], np.asarray(radii, dtype=np.float64))
        return out

    def with_blend(self, blend: float) -> TractCVSF:
        """The same sweep with its chart's sides blended towards chords by at least ``blend`` (0 to 2)."""
        import copy

        out = copy.copy(self)
        out._fixed_blend = float(blend)
        out._set_outline(*self._outline)
        return out

    def with_smoothing(self, smoothing: float) -> TractCVSF:
        """The same sweep with another thin-plate smoothing (the chart kept)."""
        import copy

        from scipy.interpolate import RBFInterpolator

        out = copy.copy(self)
        out.smoothing = float(smoothing)
        out._rbf = RBFInterpolator(self.chart, self.profiles.reshape(len(self.profiles), -1),
                                   kernel="thin_plate_spline", smoothing=out.smoothing, degree=1)
        return out

    @staticmethod
    def _cross_validate(chart, prof, seed) -> float:
        from scipy.interpolate import RBFInterpolator

        rng = np.random.default_rng(seed)
        fold = rng.permutation(len(chart)) % 5
        vals = prof.reshape(len(prof), -1)
        best, best_err = 0.0, np.inf
        # never exactly 0: tracts at one chart point (duplicates) would make the interpolation singular
        for s in (1e-6, 1e-3, 1e-2, 1e-1, 1.0, 10.0):
            err = 0.0
            for k in range(5):
                tr, te = fold != k, fold == k
                try:
                    r = RBFInterpolator(chart[tr], vals[tr], kernel="thin_plate_spline",
                                        smoothing=s * tr.sum() / 100, degree=1)
                except np.linalg.LinAlgError:
                    err = np.inf
                    break
                err += float(np.sum((r(chart[te]) - vals[te]) ** 2))
            if err < best_err:
                best, best_err = s * len(chart) / 100, err
        return best

    @staticmethod
    def _side(outline, centre, t0, t1, beta):
        """A side of the chart's square: the outline arc from angle t0 to t1 (by arc length), blended towards the
        chord between its ends by ``min(beta, 1) h + max(beta - 1, 0) (1 - h)``, ``h = |2t - 1|^4``: ``beta`` up to
        1 sharpens the corners only, from 1 to 2 it straightens the whole side (2: the chord)."""
        def end(th):
            return centre + outline(np.array([th]))[:, None] * np.array([[np.cos(th), np.sin(th)]])

        a, b = end(t0), end(t1)
        # the arc by its length, not its angle: the chart's lines spread evenly along every side
        tt = np.linspace(0.0, 1.0, 257)
        th_ = t0 + (t1 - t0) * tt
        pts = outline(th_)[:, None] * np.column_stack([np.cos(th_), np.sin(th_)])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        s /= s[-1]

        def f(t):
            t = np.asarray(t, dtype=np.float64)
            th = t0 + (t1 - t0) * np.interp(t, s, tt)
            r = outline(th)
            arc = centre + np.column_stack([r * np.cos(th), r * np.sin(th)])
            # towards the chord near the corners first (a smooth outline has no corner of its own), then along
            # the whole side: beta in [0, 1] blends the ends, beta in [1, 2] the rest up to the straight chord
            h = np.abs(2.0 * t - 1.0)[:, None] ** 4
            near = min(beta, 1.0) * h + max(beta - 1.0, 0.0) * (1.0 - h)
            return (1.0 - near) * arc + near * ((1.0 - t)[:, None] * a + t[:, None] * b)
        return f

    def _corner_blend(self, outline, centre, n: int = 41) -> float:
        """The least blend of the sides towards straight chords (0: the outline itself; 2: the quadrilateral of
        the four corners; see :meth:`_side`) for which the chart map's Jacobian is positive on an n x n grid, by
        bisection."""
        q = np.pi / 4
        g = np.linspace(0.0, 1.0, n)
        uu, vv = (x.ravel() for x in np.meshgrid(g, g, indexing="ij"))
        h = 1e-6

        def ok(beta):
            sides = [self._side(outline, centre, t0, t1, beta)
                     for t0, t1 in ((-3 * q, -q), (3 * q, q), (-3 * q, -5 * q), (-q, q))]

            def c(u, v):
                return _coons(sides[0], sides[1], sides[2], sides[3], np.clip(u, 0, 1), np.clip(v, 0, 1))
            du = c(uu + h, vv) - c(uu - h, vv)
            dv = c(uu, vv + h) - c(uu, vv - h)
            return bool(np.all(du[:, 0] * dv[:, 1] - du[:, 1] * dv[:, 0] > 0))

        if ok(0.0):
            return 0.0
        lo, hi = 0.0, 2.0
        if not ok(hi):
            raise ReconstructionError("the tracts' cross-section has no four corners in convex position: the "
                                      "region they cover is not a quadrilateral-like patch", code="TRACTS_DEGENERATE")
        for _ in range(11):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if ok(mid) else (mid, hi)
        return hi

    def chart_points(self, u, v) -> FloatArray:
        """The chart point q(u, v) of each (u, v) (shape (N, 2))."""
        b, t, left, right = self._sides
        return _coons(b, t, left, right, np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))

    def lines_at(self, q, w) -> FloatArray:
        """Points of the sweep at chart points ``q`` (N, 2) and every w of ``w``: shape (N, len(w), 3)."""
        return self._at(np.asarray(q, dtype=np.float64).reshape(-1, 2), np.asarray(w, dtype=np.float64))

    @property
    def chart_centre(self) -> FloatArray:
        """The centre of the chart's outline (2,)."""
        return self._centre

    def _at(self, q, w):
        from scipy.interpolate import CubicSpline

        prof = self._rbf(q).reshape(len(q), self.samples, 3)
        # cubic interpolation along w through the profile samples (not-a-knot), every point at once
        return CubicSpline(self._w, prof, axis=1)(w)          # (N, len(w), 3)

    def __call__(self, params: ArrayLike) -> FloatArray:
        x = np.asarray(params, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ShapeError(f"params: got shape {x.shape}; need (N, 3)")
        q = self.chart_points(x[:, 0], x[:, 1])
        out = np.empty((len(x), 3))
        ws, back = np.unique(x[:, 2], return_inverse=True)
        back = back.ravel()
        pts = self._at(q, ws)                                  # (N, len(ws), 3)
        out[:] = pts[np.arange(len(x)), back]
        return out

    def on_grid(self, u: FloatArray, v: FloatArray, w: FloatArray) -> FloatArray:
        uu, vv = np.meshgrid(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64), indexing="ij")
        q = self.chart_points(uu.ravel(), vv.ravel())
        pts = self._at(q, np.asarray(w, dtype=np.float64))
        return pts.reshape(len(u), len(v), len(w), 3)
