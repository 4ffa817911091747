"""One-dimensional B-spline bases: the building block of every solid.

A :class:`BSplineBasis` is one direction of a tensor-product solid: a degree, a
knot vector and a periodic flag. It evaluates values and derivatives (up to any
order) vectorised over points, builds design matrices, finds the parameter where
each basis function is maximal, gives Greville abscissae, and computes the exact
transfer matrix between a space and a refinement of it (knot insertion, degree
elevation, restriction to a sub-range).

Conventions
-----------
Parameters are always normalised: the domain of every basis is [0, 1].

*Open* direction (``periodic=False``): ``n`` basis functions, ``n + degree + 1``
non-decreasing knots ``t_0 .. t_{n+p}``, clamped or not; the domain is
``[t_p, t_n]``, mapped affinely onto [0, 1].

*Periodic* direction (``periodic=True``): ``n`` basis functions and ``n``
stored control points, none repeated. The knot vector holds **one period**,
``n + 1`` non-decreasing knots ``t_0 .. t_n`` with ``t_0 < t_n``; ``t_0`` and
``t_n`` are the same point of the circle, the domain is ``[t_0, t_n)``, and the
knots continue periodically, ``t_{i + n} = t_i + (t_n - t_0)``. Basis function
``j`` is the B-spline on knots ``t_j .. t_{j+p+1}``, taken modulo the period, so
it starts at knot ``t_j``. Parameters wrap: ``v`` and ``v + 1`` are the same
point.
"""

from __future__ import annotations

import operator
from functools import cached_property

import numpy as np
import scipy.linalg
import scipy.sparse

from . import _kernels
from ._errors import KnotError, ParameterError, ShapeError
from ._tolerances import DEFAULT_TOLERANCES, Tolerances
from ._typing import ArrayLike, FloatArray, IntArray

__all__ = ["BSplineBasis", "uniform_knots", "transfer_matrix"]


def _as_degree(degree, axis: str) -> int:
    try:
        p = operator.index(degree)
    except TypeError:
        raise ParameterError(f"degree in {axis}: got {degree!r}; need an integer >= 1", code="DEGREE_INVALID") from None
    if p < 1:
        raise ParameterError(f"degree in {axis}: got {p}; need an integer >= 1", code="DEGREE_INVALID")
    return p


def uniform_knots(n: int, degree: int, periodic: bool = False, *, clamped: bool = True) -> FloatArray:
    """Uniform knot vector on [0, 1] for ``n`` basis functions.

    Parameters
    ----------
    n : int
        Number of basis functions (control points) in this direction.
    degree : int
        Polynomial degree, >= 1.
    periodic : bool
        If true, return one period of ``n + 1`` knots (see module notes).
    clamped : bool
        Open directions only: repeat the end knots ``degree + 1`` times.

    Returns
    -------
    knots : ndarray, shape (n + degree + 1,) or (n + 1,)

    Examples
    --------
    >>> uniform_knots(4, 2)
    array([0. , 0. , 0. , 0.5, 1. , 1. , 1. ])
    >>> uniform_knots(4, 2, periodic=True)
    array([0.  , 0.25, 0.5 , 0.75, 1.  ])
    """
    p = _as_degree(degree, "knots")
    n = operator.index(n)
    if periodic:
        if n < p + 1:
            raise ParameterError(f"periodic basis: got {n} functions for degree {p}; need at least {p + 1}")
        return np.linspace(0.0, 1.0, n + 1)
    if n < p + 1:
        raise ParameterError(f"open basis: got {n} functions for degree {p}; need at least {p + 1}")
    if clamped:
        inner = np.linspace(0.0, 1.0, n - p + 1)
        return np.concatenate([np.zeros(p), inner, np.ones(p)])
    return np.linspace(-p / (n - p), 1.0 + p / (n - p), n + p + 1)


class BSplineBasis:
    """A one-dimensional B-spline basis (one direction of a solid).

    Parameters
    ----------
    degree : int
        Polynomial degree, >= 1 (degree 1 is piecewise linear).
    knots : array_like, shape (n + degree + 1,) or (n + 1,) if periodic
        Non-decreasing knots; see the module notes for both conventions.
    periodic : bool, default False
    axis : str, default "u"
        Name used in error messages.

    Attributes
    ----------
    degree : int
    knots : ndarray
        The knots as given (not normalised).
    periodic : bool
    n : int
        Number of basis functions (= control points in this direction).

    Examples
    --------
    >>> b = BSplineBasis(2, [0, 0, 0, 1, 2, 2, 2])
    >>> b.n
    4
    >>> vals, idx = b.evaluate([0.0, 0.25, 1.0])
    >>> np.allclose(vals[0].sum(axis=1), 1.0)
    True
    >>> BSplineBasis(2, [0, 0, 1, 1])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    myosolid._errors.KnotError: knots in u: got 4 for degree 2 and 1 control points; need at least 6 ...
    """

    def __init__(self, degree: int, knots: ArrayLike, periodic: bool = False, *, axis: str = "u",
                 tolerances: Tolerances = DEFAULT_TOLERANCES) -> None:
        p = _as_degree(degree, axis)
        try:
            t = np.ascontiguousarray(knots, dtype=np.float64)
        except (TypeError, ValueError):
            raise ShapeError(f"knots in {axis}: could not be read as numbers") from None
        if t.ndim != 1:
            raise ShapeError(f"knots in {axis}: got an array of shape {t.shape}; need a 1-D array")
        if not np.all(np.isfinite(t)):
            bad = int(np.flatnonzero(~np.isfinite(t))[0])
            raise KnotError(f"knots in {axis}: knot {bad} is {t[bad]}; need finite numbers", code="KNOT_NOT_FINITE")
        d = np.diff(t)
        if np.any(d < 0):
            bad = int(np.flatnonzero(d < 0)[0])
            raise KnotError(
                f"knots in {axis}: decreasing at index {bad + 1} ({t[bad]} then {t[bad + 1]}); "
                "need non-decreasing knots",
                code="KNOT_DECREASING")
        self.degree = p
        self.periodic = bool(periodic)
        self.axis = axis
        self.knots = t
        self.tolerances = tolerances
        self._cache: dict = {}
        if self.periodic:
            n = t.size - 1
            if n < p + 1:
                raise KnotError(
                    f"knots in {axis} (periodic): got {t.size} for degree {p}; need at least {p + 2} "
                    f"(one period: n + 1 knots for n >= {p + 1} control points)", code="KNOT_COUNT")
            a, b = t[0], t[-1]
        else:
            n = t.size - p - 1
            if n < p + 1:
                raise KnotError(
                    f"knots in {axis}: got {t.size} for degree {p} and {max(n, 0)} control points; "
                    f"need at least {2 * p + 2} (n >= {p + 1} control points)", code="KNOT_COUNT")
            a, b = t[p], t[n]
        if not b > a:
            raise KnotError(f"knots in {axis}: the domain [{a}, {b}] is empty; need a domain of positive length",
                            code="KNOT_DOMAIN_EMPTY")
        self.n = n
        self._a, self._b = float(a), float(b)
        tn = (t - a) / (b - a)
        self._check_multiplicities(tn)
        if self.periodic:
            # Unroll to n + 2p + 1 open knots: t_{-p} .. t_{n+p}.
            ext = np.concatenate([tn[n - p:n] - 1.0, tn, tn[1:p + 1] + 1.0])
            self._t = np.ascontiguousarray(ext)
            self._fmap = np.ascontiguousarray((np.arange(n + p) - p) % n, dtype=np.int64)
        else:
            self._t = np.ascontiguousarray(tn)
            self._fmap = np.arange(n, dtype=np.int64)
        # Span lookup table and reciprocal knot differences for the compiled point kernels.
        self._lut, self._inv = _kernels.knot_tables(self._t, p, self._fmap.size, 4 * self._fmap.size)

    # ------------------------------------------------------------------ checks
    def _check_multiplicities(self, tn: FloatArray) -> None:
        p, axis, tol = self.degree, self.axis, self.tolerances.knot
        if self.periodic:
            ring = tn[:-1].copy()
            ring[np.abs(ring - 1.0) <= tol] = 0.0
            values = np.sort(ring)
            groups = np.split(values, np.flatnonzero(np.diff(values) > tol) + 1)
            for g in groups:
                if g.size > p:
                    raise KnotError(
                        f"knots in {axis} (periodic): knot {g[0]:.17g} (normalised) has multiplicity {g.size}; "
                        f"need at most {p} for degree {p}", code="KNOT_MULTIPLICITY")
            return
        groups = np.split(tn, np.flatnonzero(np.diff(tn) > tol) + 1)
        for g in groups:
            inside = 0.0 + tol < g[0] < 1.0 - tol
            limit = p if inside else p + 1
            if g.size > limit:
                where = "interior" if inside else "end"
                raise KnotError(
                    f"knots in {axis}: {where} knot {g[0]:.17g} (normalised) has multiplicity {g.size}; "
                    f"need at most {limit} for degree {p}", code="KNOT_MULTIPLICITY")

    # -------------------------------------------------------------- properties
    @property
    def domain(self) -> tuple[float, float]:
        """The knot-vector domain ``(a, b)`` that the normalised [0, 1] maps to."""
        return self._a, self._b

    # ------------------------------------------- internal interface (for _solid's kernels and _usd's patches)
    @property
    def unrolled_knots(self) -> FloatArray:
        """Normalised open knots the evaluation runs on: the stored knots mapped to [0, 1], and for a periodic
        basis one period unrolled to ``t_{-p} .. t_{n+p}`` (read-only; do not modify)."""
        return self._t

    @property
    def function_map(self) -> IntArray:
        """Control-point index of each unrolled basis function: ``arange(n)`` when open, ``(m - p) mod n`` when
        periodic (the unrolled net is ``control_points[function_map]``)."""
        return self._fmap

    @property
    def kernel_tables(self) -> tuple[IntArray, FloatArray]:
        """The span lookup table and reciprocal knot differences of the compiled point kernels (_kernels)."""
        return self._lut, self._inv

    @property
    def normalised_knots(self) -> FloatArray:
        """The stored knots mapped affinely so that the domain is [0, 1]."""
        return (self.knots - self._a) / (self._b - self._a)

    @cached_property
    def clamped(self) -> bool:
        """True for an open basis whose end knots have multiplicity degree + 1."""
        if self.periodic:
            return False
        t, p = self._t, self.degree
        return bool(np.all(t[:p + 1] == t[0]) and np.all(t[-p - 1:] == t[-1]))

    @cached_property
    def clamped_start(self) -> bool:
        """True for an open basis clamped at parameter 0: ``t_1 = .. = t_p`` (= the domain start ``t_p``).

        Then only the first basis function is non-zero at 0, so the first layer of
        control points is the solid's face there (a cylinder's axis). ``t_0`` lies
        outside the domain and does not matter.
        """
        if self.periodic:
            return False
        t, p, tol = self._t, self.degree, self.tolerances.knot
        return bool(np.all(np.abs(t[1:p + 1] - t[p]) <= tol))

    @cached_property
    def breakpoints(self) -> FloatArray:
        """Distinct knots inside the normalised domain [0, 1], both ends included."""
        t = self._t
        inner = t[(t >= 0.0) & (t <= 1.0)]
        keep = np.concatenate([[True], np.diff(inner) > self.tolerances.knot])
        return inner[keep]

    @property
    def n_spans(self) -> int:
        """Number of non-empty knot spans in the domain."""
        return self.breakpoints.size - 1

    def signature(self) -> tuple:
        """Hashable identity of the basis (degree, periodic, normalised knots)."""
        return (self.degree, self.periodic, self._t.tobytes())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BSplineBasis):
            return NotImplemented
        return self.signature() == other.signature()

    def __hash__(self) -> int:
        return hash(self.signature())

    def __repr__(self) -> str:
        kind = "periodic" if self.periodic else ("clamped" if self.clamped else "open")
        return f"BSplineBasis(degree={self.degree}, n={self.n}, {kind}, axis={self.axis!r})"

    # -------------------------------------------------------------- evaluation
    def prepare(self, x: ArrayLike) -> FloatArray:
        """Check parameters and bring them into the domain (wrap if periodic).

        Open directions accept [0, 1] (a rounding overshoot of ``tolerances.parameter`` is clipped);
        anything else raises :class:`ParameterError`.
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise ParameterError(f"parameters in {self.axis}: got non-finite values; need finite numbers",
                                 code="PARAMETER_NOT_FINITE")
        if self.periodic:
            return x - np.floor(x)
        slack = self.tolerances.parameter
        if x.size and (x.min() < -slack or x.max() > 1.0 + slack):
            raise ParameterError(
                f"parameters in {self.axis}: got values in [{x.min():.17g}, {x.max():.17g}]; need [0, 1]",
                code="PARAMETER_OUT_OF_DOMAIN")
        return np.clip(x, 0.0, 1.0)

    def evaluate(self, x: ArrayLike, nderiv: int = 0) -> tuple[FloatArray, IntArray]:
        """Non-zero basis functions at points and their derivatives.

        Parameters
        ----------
        x : array_like, shape (N,)
            Normalised parameters.
        nderiv : int
            Highest derivative order (0 gives values only).

        Returns
        -------
        values : ndarray, shape (nderiv + 1, N, degree + 1)
            ``values[r, i, a]`` is the r-th derivative of basis function ``indices[i, a]`` at ``x[i]``.
        indices : ndarray, shape (N, degree + 1)
            Control-point indices (wrapped for periodic bases).
        """
        nd = operator.index(nderiv)
        if nd < 0:
            raise ParameterError(f"nderiv: got {nd}; need >= 0")
        x = np.atleast_1d(self.prepare(x)).ravel()
        p = self.degree
        values = np.empty((nd + 1, x.size, p + 1))
        first = np.empty(x.size, dtype=np.int64)
        _kernels.basis_table(self._t, p, self._fmap.size, x, nd, values, first)
        indices = self._fmap[first[:, None] + np.arange(p + 1)]
        return values, indices

    def dense(self, x: ArrayLike, nderiv: int = 0) -> FloatArray:
        """Dense design matrix of the ``nderiv``-th derivative, shape (N, n)."""
        values, indices = self.evaluate(x, nderiv)
        out = np.zeros((indices.shape[0], self.n))
        rows = np.broadcast_to(np.arange(indices.shape[0])[:, None], indices.shape)
        np.add.at(out, (rows, indices), values[nderiv])
        return out

    def design_matrix(self, x: ArrayLike, nderiv: int = 0) -> scipy.sparse.csr_array:
        """Sparse (CSR) design matrix of the ``nderiv``-th derivative, shape (N, n)."""
        values, indices = self.evaluate(x, nderiv)
        n_pts, k = indices.shape
        m = scipy.sparse.csr_array((values[nderiv].ravel(), indices.ravel(), np.arange(0, n_pts * k + 1, k)),
                                   shape=(n_pts, self.n))
        m.sum_duplicates()
        return m

    # ----------------------------------------------------------- special sites
    def greville(self) -> FloatArray:
        """Greville abscissae (knot averages), one per basis function, wrapped into [0, 1) if periodic."""
        p, t = self.degree, self._t
        off = p if self.periodic else 0
        g = np.array([t[j + off + 1:j + off + p + 1].mean() for j in range(self.n)])
        return g - np.floor(g) if self.periodic else g

    def support(self, j: int) -> tuple[float, float]:
        """Normalised support ``[lo, hi]`` of basis function ``j`` (``hi`` may exceed 1 if periodic)."""
        p, t = self.degree, self._t
        off = p if self.periodic else 0
        return float(t[j + off]), float(t[j + off + p + 1])

    def _single(self, j: int, x: FloatArray, nd: int) -> FloatArray:
        """The nd-th derivative of basis function j at x (wrapped if periodic), zero off its support."""
        x = np.asarray(x, dtype=np.float64)
        if not self.periodic:
            x = np.clip(x, 0.0, 1.0)
        values, indices = self.evaluate(x, nd)
        hit = indices == j
        return np.where(hit, values[nd], 0.0).sum(axis=1)

    def maxima(self) -> FloatArray:
        """Parameter where each basis function reaches its maximum.

        Found exactly (to rounding): the best point of a dense sampling of each
        function's support (knots included), then Newton's method on B'(x) = 0
        around it; a maximum at a kink (degree 1, or a knot of multiplicity equal
        to the degree) stays on the knot.

        Returns
        -------
        x : ndarray, shape (n,)
            Normalised parameter of the maximum of each function, wrapped into
            [0, 1) for a periodic basis; clamped ends give exactly 0 and 1.

        Examples
        --------
        >>> BSplineBasis(2, [0, 0, 0, 1, 1, 1]).maxima()
        array([0. , 0.5, 1. ])
        """
        p, t = self.degree, self._t
        off = p if self.periodic else 0
        out = np.empty(self.n)
        for j in range(self.n):
            ks = np.unique(t[j + off:j + off + p + 2])
            xs = np.unique(np.concatenate([np.linspace(a, b, 33)
                                           for a, b in zip(ks[:-1], ks[1:], strict=True) if b > a]))
            if not self.periodic:
                xs = xs[(xs >= 0.0) & (xs <= 1.0)]
            vals = self._single(j, xs, 0)
            i = int(np.argmax(vals))
            best, fbest = xs[i], vals[i]
            lo = xs[max(i - 1, 0)]
            hi = xs[min(i + 1, xs.size - 1)]
            xn = best
            for _ in range(50):
                d1 = self._single(j, np.array([xn]), 1)[0]
                d2 = self._single(j, np.array([xn]), 2)[0]
                if not d2 < 0.0:
                    break
                step = d1 / d2
                xn = min(max(xn - step, lo), hi)
                if abs(step) <= 4e-16:
                    break
            if self._single(j, np.array([xn]), 0)[0] > fbest:
                best = xn
            out[j] = best
        return out - np.floor(out) if self.periodic else out

    def gauss_table(self, points_per_span: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Gauss-Legendre rule on every knot span with dense basis tables (cached per basis).

        Returns ``(x, weights, B, dB)`` with ``B[q, i] = B_i(x_q)`` and ``dB`` its derivative.
        """
        key = ("gauss", int(points_per_span))
        hit = self._cache.get(key)
        if hit is None:
            g, gw = np.polynomial.legendre.leggauss(points_per_span)
            br = self.breakpoints
            h = (br[1:] - br[:-1])[:, None]
            x = (br[:-1, None] + 0.5 * h * (g + 1.0)).ravel()
            wts = (0.5 * h * gw).ravel()
            hit = (x, wts, self.dense(x, 0), self.dense(x, 1))
            self._cache[key] = hit
        return hit

    def row(self, x: float, nderiv: int = 0) -> FloatArray:
        """Dense row of all basis functions (or a derivative) at one parameter, shape (1, n) (cached)."""
        key = ("row", float(x), int(nderiv))
        hit = self._cache.get(key)
        if hit is None:
            hit = self.dense(np.array([float(x)]), nderiv)
            self._cache[key] = hit
        return hit

    # -------------------------------------------------------------- refinement
    def reversed(self) -> tuple[BSplineBasis, IntArray]:
        """The basis of the reversed parameter, and how its functions map onto these.

        Returns ``(basis, order)``: function ``j`` of ``basis`` at ``1 - x`` (normalised) is function ``order[j]``
        of this one at ``x``. Open: ``order`` is ``n - 1 .. 0``; periodic: the permutation of the wrapped
        functions, found by comparing the two design matrices (exact up to rounding). A spline with control
        points ``c`` is the spline of ``basis`` with control points ``c[order]``, run the other way.
        """
        a, b = self.domain
        rev = BSplineBasis(self.degree, (a + b) - self.knots[::-1], self.periodic, axis=self.axis,
                           tolerances=self.tolerances)
        if not self.periodic:
            return rev, np.arange(self.n - 1, -1, -1, dtype=np.int64)
        x = (np.arange(8 * self.n) + 0.5) / (8 * self.n)
        mine, theirs = self.dense(x), rev.dense(1.0 - x)
        order = np.argmax(np.abs(mine.T @ theirs), axis=0)
        if not np.allclose(mine[:, order], theirs, rtol=0.0, atol=1e-9):
            raise RuntimeError(f"knots in {self.axis}: the reversed periodic basis is no permutation of this one")
        return rev, order.astype(np.int64)

    def with_knots_inserted(self, new_knots: ArrayLike) -> BSplineBasis:
        """The basis with extra knots (normalised parameters in the domain) inserted."""
        x = np.atleast_1d(np.asarray(new_knots, dtype=np.float64))
        if x.size == 0:
            return self
        x = self.prepare(x)
        t = self.normalised_knots
        if self.periodic:
            merged = np.sort(np.concatenate([t[:-1], x]))
            merged = np.concatenate([merged, [1.0]])
        else:
            merged = np.sort(np.concatenate([t, x]))
        return BSplineBasis(self.degree, merged, self.periodic, axis=self.axis, tolerances=self.tolerances)

    def elevated(self, times: int = 1) -> BSplineBasis:
        """The basis of degree ``degree + times`` containing this one (every knot one more time per step)."""
        times = operator.index(times)
        if times < 0:
            raise ParameterError(f"degree elevation in {self.axis}: got {times}; need >= 0")
        if times == 0:
            return self
        if not self.periodic and not self.clamped:
            raise ParameterError(f"degree elevation in {self.axis}: needs a clamped or periodic knot vector",
                                 code="ELEVATION_UNCLAMPED")
        t = self.normalised_knots
        tol = self.tolerances.knot
        if self.periodic:
            ring = t[:-1]
            distinct = ring[np.concatenate([[True], np.diff(ring) > tol])]
            merged = np.sort(np.concatenate([ring] + [distinct] * times))
            merged = np.concatenate([merged, [1.0]])
        else:
            distinct = t[np.concatenate([[True], np.diff(t) > tol])]
            merged = np.sort(np.concatenate([t] + [distinct] * times))
        return BSplineBasis(self.degree + times, merged, self.periodic, axis=self.axis, tolerances=self.tolerances)

    def restricted(self, lo: float, hi: float) -> BSplineBasis:
        """Clamped open basis on the normalised sub-range [lo, hi] with this basis's interior knots.

        The restriction of any function of this space to [lo, hi] lies exactly
        in the returned space (re-parameterised to [0, 1]).
        """
        lo, hi = float(lo), float(hi)
        if not (0.0 <= lo < hi <= 1.0):
            raise ParameterError(f"sub-range in {self.axis}: got [{lo}, {hi}]; need 0 <= lo < hi <= 1")
        p, tol = self.degree, self.tolerances.knot
        t = self._t
        inner = t[(t > lo + tol) & (t < hi - tol)]
        knots = np.concatenate([[lo] * (p + 1), inner, [hi] * (p + 1)])
        return BSplineBasis(p, (knots - lo) / (hi - lo), False, axis=self.axis, tolerances=self.tolerances)


def transfer_matrix(old: BSplineBasis, new: BSplineBasis, *, lo: float = 0.0, hi: float = 1.0,
                    tolerances: Tolerances = DEFAULT_TOLERANCES) -> FloatArray:
    """Exact change of basis from ``old`` into a space ``new`` that contains it.

    Returns ``A`` of shape (new.n, old.n) such that for any coefficients ``c``,
    ``sum_i old_i(x) c_i == sum_k new_k(s) (A @ c)_k`` where ``x = lo + s (hi - lo)``.
    It solves the collocation system at the Greville abscissae of ``new``
    (Schoenberg-Whitney holds there) and checks at a second set of points that
    the old space is really contained; otherwise raises ``ParameterError``.
    """
    s = new.greville()
    n_new = new.dense(s)
    x = lo + s * (hi - lo)
    rhs = old.dense(x)
    a = scipy.linalg.solve(n_new, rhs)
    check_s = np.linspace(0.0, 1.0, 7 * new.n + 3)
    err = np.abs(new.dense(check_s) @ a - old.dense(lo + check_s * (hi - lo))).max()
    if err > tolerances.transfer:
        raise ParameterError(
            f"basis in {old.axis}: the target space does not contain the source space (residual {err:.3g})",
            code="TRANSFER_NOT_EXACT")
    a[np.abs(a) < 1e-15] = 0.0
    return a
