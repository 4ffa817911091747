"""The baseline the reconstruction benchmark compares against: a quadratic loft through the contours.

Built here from scipy alone (``scipy.interpolate.make_interp_spline``), as a user lofting contours would:
each contour turned counter-clockwise, resampled at ``n`` points by arc length, its start the cyclic shift
that best matches the previous contour (the first starts on a fixed direction); a periodic quadratic
spline around each contour and a quadratic spline through the stack, parameterised by height; the two end
contours closed by flat fans. Its surface is a triangle mesh fine enough (8 segments per ring interval and
per gap) that the tessellation adds nothing measurable.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.interpolate import make_interp_spline


def _ccw(loop: np.ndarray, axis: int) -> np.ndarray:
    a, b = (axis + 1) % 3, (axis + 2) % 3
    x, y = loop[:, a], loop[:, b]
    return loop if np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0 else loop[::-1]


def _by_arc(loop: np.ndarray, n: int, shift: float = 0.0) -> np.ndarray:
    closed = np.vstack([loop, loop[:1]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    t = ((shift + np.arange(n) / n) % 1.0) * s[-1]
    return np.stack([np.interp(t, s, closed[:, d]) for d in range(3)], -1)


def loft_rings(contours, heights, axis: int, n: int = 32) -> np.ndarray:
    """(K, n, 3) ring points: arc-length resampled, aligned contour to contour."""
    ref = np.eye(3)[(axis + 1) % 3]
    fine = 16 * n
    rings, prev = [], None
    for c in contours:
        c = _ccw(np.asarray(c, dtype=np.float64), axis)
        dense = _by_arc(c, fine)
        cen = dense.mean(axis=0)
        if prev is None:
            start = int(np.argmax((dense - cen) @ ref))
        else:
            cost = [np.sum((np.roll(dense - cen, -k, axis=0) - (prev - prev.mean(axis=0))) ** 2) for k in range(fine)]
            start = int(np.argmin(cost))
        prev = np.roll(dense, -start, axis=0)
        rings.append(_by_arc(c, n, start / fine))
    return np.array(rings)


def loft_mesh(contours, heights, axis: int, n: int = 32, per: int = 8) -> trimesh.Trimesh:
    """The closed loft surface as a triangle mesh (see the module notes)."""
    rings = loft_rings(contours, heights, axis, n)
    h = np.asarray(heights, dtype=np.float64)
    t = (h - h[0]) / (h[-1] - h[0])
    # around each ring: periodic quadratic through its n points
    v = np.arange(n + 1) / n
    vv = np.arange(per * n) / (per * n)
    around = np.stack([make_interp_spline(v, np.vstack([r, r[:1]]), k=2, bc_type="periodic")(vv) for r in rings])
    ww = np.unique(np.concatenate([np.linspace(a, b, per + 1) for a, b in zip(t[:-1], t[1:], strict=True)]))
    grid = make_interp_spline(t, around, k=2, axis=0)(ww)            # (W, V, 3)
    nw, nv = grid.shape[:2]
    verts = grid.reshape(-1, 3)
    j, i = np.meshgrid(np.arange(nw - 1), np.arange(nv), indexing="ij")
    a = (j * nv + i).ravel()
    b = (j * nv + (i + 1) % nv).ravel()
    c, d = a + nv, b + nv
    faces = [np.stack([a, b, d], -1), np.stack([a, d, c], -1)]
    c0 = len(verts)
    verts = np.vstack([verts, grid[0].mean(axis=0), grid[-1].mean(axis=0)])
    ring0, ring1 = np.arange(nv), (nw - 1) * nv + np.arange(nv)
    faces.append(np.stack([np.full(nv, c0), np.roll(ring0, -1), ring0], -1))
    faces.append(np.stack([np.full(nv, c0 + 1), ring1, np.roll(ring1, -1)], -1))
    mesh = trimesh.Trimesh(verts, np.vstack(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh
