"""Factories for canonical solids: boxes, cylinders and tubes of known shape.

Tests and users start from these: their geometry is known in closed form, so
they serve as oracles (the identity-map box, the straight cylinder).
"""

from __future__ import annotations

import numpy as np

from ._basis import BSplineBasis, uniform_knots
from ._errors import ParameterError
from ._solid import BSplineSolid, as_triple
from ._typing import ArrayLike

__all__ = ["box", "cylinder", "tube", "ring_radius_factor"]


def _check_positive(name: str, value) -> float:
    x = float(value)
    if not np.isfinite(x) or x <= 0:
        raise ParameterError(f"{name}: got {value!r}; need a finite number > 0")
    return x


def box(size: ArrayLike = (1.0, 1.0, 1.0), *, origin: ArrayLike = (0.0, 0.0, 0.0), shape=(4, 4, 4),
        degree=3) -> BSplineSolid:
    """The box ``origin + [0, size_x] x [0, size_y] x [0, size_z]`` as an exact affine map of [0, 1]^3.

    Control points sit at the Greville abscissae, so ``V(u, v, w) = origin + size * (u, v, w)``
    exactly (linear precision of clamped B-splines).

    Examples
    --------
    >>> s = box(shape=(3, 4, 5), degree=(2, 3, 1))
    >>> s.evaluate([[0.25, 0.5, 0.75]])
    array([[0.25, 0.5 , 0.75]])
    """
    size = np.broadcast_to(np.asarray(size, dtype=np.float64), (3,))
    origin = np.asarray(origin, dtype=np.float64)
    shape, degree = as_triple(shape, "shape"), as_triple(degree, "degree")
    knots = [uniform_knots(n, p) for n, p in zip(shape, degree, strict=True)]
    g = [BSplineBasis(p, k).greville() for p, k in zip(degree, knots, strict=True)]
    gu, gv, gw = np.meshgrid(*g, indexing="ij")
    cp = origin + np.stack([gu, gv, gw], axis=-1) * size
    return BSplineSolid(degree, knots, cp, (False, False, False), topology="box")


def ring_radius_factor(n: int, degree: int) -> float:
    """Control-polygon radius of a uniform periodic ring whose curve meets the unit circle at its Greville points.

    For uniform periodic knots and control points on a circle of radius rho at
    the angles of the Greville abscissae, the curve passes through radius
    ``rho * c`` at those angles by symmetry; this returns ``1 / c``.
    """
    b = BSplineBasis(degree, uniform_knots(n, degree, periodic=True), periodic=True)
    g = b.greville()
    row = b.dense(g[:1])[0]
    c = float(row @ np.cos(2 * np.pi * (g - g[0])))
    return 1.0 / c


def _ring(n_v: int, degree_v: int):
    b = BSplineBasis(degree_v, uniform_knots(n_v, degree_v, periodic=True), periodic=True, axis="v")
    theta = 2 * np.pi * b.greville()
    rho = ring_radius_factor(n_v, degree_v)
    return b, rho * np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def cylinder(radius: float = 1.0, length: float = 1.0, *, shape=(4, 8, 4), degree=3) -> BSplineSolid:
    """A straight cylinder along +z from z = 0 to z = length: the muscle lattice.

    u runs from the axis (u = 0, a collapsed row) to the outer surface, v around
    the axis (periodic, counter-clockwise seen from +z), w along the axis.

    The cross-section is the periodic B-spline ring that meets the circle of the
    given radius at its Greville angles (a polynomial spline cannot be an exact
    circle); radially the map is exactly linear, so the cross-section at any w
    is the ring scaled by u, and the volume is ``length`` times the ring's area.

    Examples
    --------
    >>> s = cylinder(2.0, 5.0, shape=(3, 8, 3), degree=(2, 3, 2))
    >>> s.topology, s.shape
    ('cylinder', (3, 8, 3))
    """
    radius = _check_positive("radius", radius)
    length = _check_positive("length", length)
    (nu, nv, nw), (pu, pv, pw) = as_triple(shape, "shape"), as_triple(degree, "degree")
    if nu < 2:
        raise ParameterError(f"shape in u: got {nu}; a cylinder needs at least 2 (axis and surface)")
    ku, kw = uniform_knots(nu, pu), uniform_knots(nw, pw)
    gu = BSplineBasis(pu, ku).greville()
    gw = BSplineBasis(pw, kw).greville()
    bv, ring = _ring(nv, pv)
    cp = np.empty((nu, nv, nw, 3))
    cp[..., :2] = radius * gu[:, None, None, None] * ring[None, :, None, :]
    cp[..., 2] = length * gw[None, None, :]
    return BSplineSolid((pu, pv, pw), (ku, bv.knots, kw), cp, (False, True, False), topology="cylinder")


def tube(inner_radius: float = 0.5, outer_radius: float = 1.0, length: float = 1.0, *, shape=(4, 8, 4),
         degree=3) -> BSplineSolid:
    """A straight tube along +z: u from the inner surface (u = 0) to the outer one (u = 1)."""
    ri = _check_positive("inner_radius", inner_radius)
    ro = _check_positive("outer_radius", outer_radius)
    if ro <= ri:
        raise ParameterError(f"outer_radius: got {ro} for inner radius {ri}; need outer > inner")
    length = _check_positive("length", length)
    (nu, nv, nw), (pu, pv, pw) = as_triple(shape, "shape"), as_triple(degree, "degree")
    ku, kw = uniform_knots(nu, pu), uniform_knots(nw, pw)
    gu = BSplineBasis(pu, ku).greville()
    gw = BSplineBasis(pw, kw).greville()
    bv, ring = _ring(nv, pv)
    r = ri + (ro - ri) * gu
    cp = np.empty((nu, nv, nw, 3))
    cp[..., :2] = r[:, None, None, None] * ring[None, :, None, :]
    cp[..., 2] = length * gw[None, None, :]
    return BSplineSolid((pu, pv, pw), (ku, bv.knots, kw), cp, (False, True, False), topology="tube")
