"""B-spline curves and surfaces: iso-curves (fibres) and iso-surfaces (faces) of a solid."""

from __future__ import annotations

import numpy as np

from ._basis import BSplineBasis
from ._errors import ShapeError
from ._typing import ArrayLike, FloatArray

__all__ = ["BSplineCurve", "BSplineSurface"]


class BSplineCurve:
    """A B-spline curve C(t) = sum_i B_i(t) P_i in 3-D.

    Parameters
    ----------
    basis : BSplineBasis
    control_points : ndarray, shape (n, 3)

    Notes
    -----
    A fibre of a solid is the curve along w at fixed (u, v); its control points
    are ``P_k = sum_ij B_i(u) B_j(v) C_ijk``, so it is exact, not sampled.
    """

    def __init__(self, basis: BSplineBasis, control_points: ArrayLike) -> None:
        cp = np.ascontiguousarray(control_points, dtype=np.float64)
        if cp.shape != (basis.n, 3):
            raise ShapeError(f"curve control points: got shape {cp.shape}; need ({basis.n}, 3)")
        self.basis = basis
        self.control_points = cp

    @property
    def degree(self) -> int:
        return self.basis.degree

    def evaluate(self, t: ArrayLike, nderiv: int = 0) -> FloatArray:
        """Points (or the ``nderiv``-th derivative) at parameters ``t``, shape (N, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return self.basis.design_matrix(t, nderiv) @ self.control_points

    def tangent(self, t: ArrayLike) -> FloatArray:
        """Unit tangents, shape (N, 3)."""
        d = self.evaluate(t, 1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def length(self, *, points_per_span: int = 16) -> float:
        """Arc length by Gauss-Legendre quadrature on every knot span (exact to ~1e-12 for smooth fibres)."""
        x, w = np.polynomial.legendre.leggauss(points_per_span)
        br = self.basis.breakpoints
        a, b = br[:-1, None], br[1:, None]
        t = (0.5 * (b - a) * x + 0.5 * (b + a)).ravel()
        wt = (0.5 * (b - a) * w).ravel()
        return float(np.linalg.norm(self.evaluate(t, 1), axis=1) @ wt)

    def polyline(self, n: int) -> FloatArray:
        """``n`` points at uniform parameters, shape (n, 3)."""
        return self.evaluate(np.linspace(0.0, 1.0, n))


class BSplineSurface:
    """A tensor-product B-spline surface S(s, t) = sum_ij B_i(s) B_j(t) P_ij.

    Parameters
    ----------
    bases : tuple of two BSplineBasis
    control_points : ndarray, shape (n_s, n_t, 3)
    """

    def __init__(self, bases: tuple[BSplineBasis, BSplineBasis], control_points: ArrayLike) -> None:
        cp = np.ascontiguousarray(control_points, dtype=np.float64)
        need = (bases[0].n, bases[1].n, 3)
        if cp.shape != need:
            raise ShapeError(f"surface control points: got shape {cp.shape}; need {need}")
        self.bases = bases
        self.control_points = cp

    def evaluate_grid(self, s: ArrayLike, t: ArrayLike, nderiv: tuple[int, int] = (0, 0)) -> FloatArray:
        """Points (or partial derivatives) on the grid s x t, shape (len(s), len(t), 3)."""
        bs = self.bases[0].dense(np.atleast_1d(s), nderiv[0])
        bt = self.bases[1].dense(np.atleast_1d(t), nderiv[1])
        return np.einsum("ai,bj,ijd->abd", bs, bt, self.control_points, optimize=True)

    def evaluate(self, st: ArrayLike, nderiv: tuple[int, int] = (0, 0)) -> FloatArray:
        """Points (or partial derivatives) at scattered (s, t), shape (N, 3)."""
        st = np.atleast_2d(np.asarray(st, dtype=np.float64))
        ms = self.bases[0].design_matrix(st[:, 0], nderiv[0])
        mt = self.bases[1].design_matrix(st[:, 1], nderiv[1])
        # out[n] = sum_j mt[n, j] sum_i ms[n, i] P[i, j]
        ps = (ms @ self.control_points.reshape(self.bases[0].n, -1)).reshape(-1, self.bases[1].n, 3)
        return np.einsum("nj,njd->nd", mt.toarray(), ps)

    def normals(self, st: ArrayLike) -> FloatArray:
        """Unit normals S_s x S_t at scattered (s, t), shape (N, 3).

        Where S_s x S_t vanishes (a collapsed edge such as the axis of a cap),
        the limit direction S_s x S_st (or S_st x S_t) is used instead.
        """
        ds = self.evaluate(st, (1, 0))
        dt = self.evaluate(st, (0, 1))
        n = np.cross(ds, dt)
        size = np.linalg.norm(n, axis=1)
        scale = np.maximum(np.linalg.norm(ds, axis=1), np.linalg.norm(dt, axis=1)) ** 2
        bad = size <= 1e-10 * scale
        if np.any(bad):
            dst = self.evaluate(np.atleast_2d(st)[bad], (1, 1))
            a = np.cross(ds[bad], dst)
            b = np.cross(dst, dt[bad])
            n[bad] = np.where(np.linalg.norm(a, axis=1)[:, None] > np.linalg.norm(b, axis=1)[:, None], a, b)
            size = np.linalg.norm(n, axis=1)
        return n / size[:, None]
