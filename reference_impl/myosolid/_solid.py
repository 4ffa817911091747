"""The trivariate tensor-product B-spline solid.

``V(u, v, w) = sum_ijk B_i(u) B_j(v) B_k(w) C_ijk`` with parameters in [0, 1]^3.
Evaluation has two paths: scattered points through a compiled per-point kernel,
and grids through dense 1-D basis tables contracted one direction at a time
(sum factorisation). Volume is exact Gauss-Legendre quadrature of det J; the
positivity certificate bounds det J from below on every knot span through its
Bernstein coefficients.
"""

from __future__ import annotations

import functools
import itertools
import math
import operator
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import _kernels
from ._basis import BSplineBasis, transfer_matrix
from ._errors import ParameterError, ShapeError, TopologyError
from ._surfaces import BSplineCurve, BSplineSurface
from ._tolerances import DEFAULT_TOLERANCES, Tolerances
from ._typing import ArrayLike, FloatArray

__all__ = ["as_triple", "sample_residual", "lattice_mismatch", "TOPOLOGY_PERIODIC", "BSplineSolid", "VolumeRule",
           "JacobianCertificate", "TOPOLOGIES", "AXES", "grid_contract"]

AXES = ("u", "v", "w")
TOPOLOGIES = ("box", "cylinder", "tube")
# values of det J per slab of the certificate grid (see BSplineSolid._certificate_grid)
CERTIFICATE_SLAB = 1 << 18
# The periodic flags each topology has (spec #topology): the one table the constructor and the validator use.
TOPOLOGY_PERIODIC = {"box": (False, False, False), "cylinder": (False, True, False), "tube": (False, True, False)}


def lattice_mismatch(bases, shape) -> tuple[int, str] | None:
    """The first direction whose lattice size disagrees with its knot vector, with the message (spec
    ``#lattice``, code ``LATTICE_SHAPE``); None when the lattice fits the bases."""
    for a, b in enumerate(bases):
        if shape[a] != b.n:
            kind = f"one period of {b.knots.size} knots holds n + 1" if b.periodic else "n + degree + 1 knots"
            return a, (f"control points in {AXES[a]}: got {shape[a]} for {b.knots.size} knots of degree "
                       f"{b.degree}; need {b.n} ({kind})")
    return None


def _axis_index(axis) -> int:
    if isinstance(axis, str):
        if axis not in AXES:
            raise ParameterError(f"axis: got {axis!r}; need one of 'u', 'v', 'w'")
        return AXES.index(axis)
    a = operator.index(axis)
    if a not in (0, 1, 2):
        raise ParameterError(f"axis: got {a}; need 0, 1 or 2")
    return a


def as_triple(value, name: str) -> tuple:
    """One value per direction (u, v, w): a sequence of 3 as a tuple, a scalar repeated (shapes and degrees)."""
    if isinstance(value, (list, tuple)):
        if len(value) != 3:
            raise ParameterError(f"{name}: got {len(value)} entries; need 3 (one per direction u, v, w)")
        return tuple(value)
    return (value, value, value)


def _contract_axis(x: FloatArray, table: FloatArray, axis: int) -> FloatArray:
    """Contract axis ``axis`` of x (m0, m1, m2, d) with table (R, m_axis), keeping C order, no transposes."""
    m0, m1, m2, d = x.shape
    r = table.shape[0]
    if axis == 0:
        return (table @ x.reshape(m0, -1)).reshape(r, m1, m2, d)
    if axis == 1:
        return np.matmul(table, x.reshape(m0, m1, m2 * d)).reshape(m0, r, m2, d)
    return np.matmul(table, x.reshape(m0 * m1, m2, d)).reshape(m0, m1, r, d)


@functools.lru_cache(maxsize=4096)
def _contraction_order(shape: tuple, rows: tuple) -> tuple:
    """Cheapest order of the three contractions under a flops + per-product-call cost model."""
    best: tuple[int, ...] = (0, 1, 2)
    best_cost = float("inf")
    d = shape[3]
    for order in itertools.permutations(range(3)):
        dims = list(shape[:3])
        cost = 0.0
        for a in order:
            others = 1
            for b in range(3):
                if b != a:
                    others *= dims[b]
            calls = 1 if a == 0 else (dims[0] if a == 1 else dims[0] * dims[1])
            cost += 2.0 * rows[a] * dims[a] * others * d + 2000.0 * calls
            dims[a] = rows[a]
        if cost < best_cost:
            best, best_cost = order, cost
    return best


def _triple(a, b, c):
    """``a . (b x c)`` for vectors given by their components ``a[0], a[1], a[2]`` (arrays of one shape)."""
    return (a[0] * (b[1] * c[2] - b[2] * c[1]) + a[1] * (b[2] * c[0] - b[0] * c[2])
            + a[2] * (b[0] * c[1] - b[1] * c[0]))


def grid_contract(bu: FloatArray, bv: FloatArray, bw: FloatArray, cp: FloatArray) -> FloatArray:
    """Contract a lattice with dense 1-D basis tables: ``out[a,b,c] = sum B_u[a,i] B_v[b,j] B_w[c,k] C[i,j,k]``.

    ``cp`` has shape (n_u, n_v, n_w, d) for any number of columns d (a batch of
    lattices can be laid side by side as columns). Each step is one (batched)
    matrix product writing C-ordered output; the order of the three steps is
    chosen by a cost model (a direction that shrinks goes first).
    """
    tables = (bu, bv, bw)
    order = _contraction_order(cp.shape, tuple(t.shape[0] for t in tables))
    x = cp
    for a in order:
        x = _contract_axis(x, tables[a], a)
    return x


def axis_spread(control_points) -> tuple[FloatArray, float]:
    """The collapsed-axis measure of the format (spec ``#collapsed-axis``), in one place.

    Returns ``(spread, L)``: ``spread[k] = max_j |C_0jk - C_00k|`` (Euclidean) for each
    ``w`` index ``k`` of a lattice ``(n_u, n_v, n_w, 3)``, and ``L`` the largest extent
    of the lattice's bounding box (1 for a lattice of one point). The axis is
    collapsed when ``spread <= 1e-9 L`` for every ``k``.
    """
    cp = np.asarray(control_points, dtype=np.float64)
    comp = np.ascontiguousarray(cp.reshape(-1, 3).T)      # component-major: reductions along rows are fast
    scale = float((comp.max(axis=1) - comp.min(axis=1)).max()) or 1.0
    diff = cp[0] - cp[0, :1]
    return np.sqrt(np.einsum("jkd,jkd->jk", diff, diff)).max(axis=0), scale


def sample_residual(solid: BSplineSolid, params, points) -> tuple[float, float]:
    """How far a solid misses points it was fitted through (spec ``#samples``, one rule for the validator's
    ``SAMPLE_RESIDUAL`` and the fit report): the largest Euclidean distance ``|V(params[n]) - points[n]|`` in
    mm, and that over the diagonal of the control lattice's bounding box."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    res = float(np.linalg.norm(solid.evaluate(params) - pts, axis=1).max()) if pts.size else 0.0
    diag = float(np.linalg.norm(np.diff(solid.bounding_box(), axis=0))) or 1.0
    return res, res / diag


class VolumeRule:
    """The exact volume of every lattice on a set of bases: the flux of ``x / 3`` through the faces, kept tables.

    ``V = 1/3 sum_faces +- int x . (x_s x x_t) ds dt`` over both ends of every
    non-periodic direction (divergence theorem); with ceil(3p/2) Gauss-Legendre
    points per knot span and direction the rule integrates each face's
    polynomial (degree 3p - 1 per direction) exactly. ``V`` is a cubic form in
    the control points, so the rule also gives the exact gradient and, through
    :meth:`cubic`, the exact volume along any line of lattices. The tables
    depend only on the bases: a deformation loop builds the rule once
    (``BSplineSolid.volume_rule`` keeps one with the solid).

    A face whose control net is one point along a direction (a cylinder's
    collapsed axis) has zero area and is skipped.
    """

    def __init__(self, bases) -> None:
        self.shape = tuple(b.n for b in bases)
        self._faces = []
        for a in range(3):
            if bases[a].periodic:
                continue
            e1, e2 = (a + 1) % 3, (a + 2) % 3
            m1, m2 = (math.ceil(3 * bases[e].degree / 2) for e in (e1, e2))
            _, w1, b1, d1 = bases[e1].gauss_table(m1)
            _, w2, b2, d2 = bases[e2].gauss_table(m2)
            for side in (0, 1):
                row = bases[a].row(float(side))[0]
                nz = np.flatnonzero(row)
                weights = np.outer(w2, w1) * (1.0 if side else -1.0) / 3.0          # (m2, m1)
                self._faces.append(((a, e1, e2), row[nz], nz, np.ascontiguousarray(b1.T), np.ascontiguousarray(d1.T),
                                    np.vstack([b2, d2]), b2, np.ascontiguousarray(b2.T), b1, weights))

    @staticmethod
    def _net(cp: FloatArray, axes, row: FloatArray, nz) -> FloatArray:
        """The face's control net, component-major (3, n_e2, n_e1)."""
        a, e1, e2 = axes
        lat = np.moveaxis(cp, (3, a, e2, e1), (0, 1, 2, 3))
        return lat[:, nz[0]] * row[0] if nz.size == 1 else np.tensordot(row, lat[:, nz], axes=(0, 1))

    @staticmethod
    def _fields(net: FloatArray, b1t, d1t, bd2, b2):
        """Position and the two tangents on the face's Gauss grid, component-major, each (3, m2, m1)."""
        xb = net @ b1t                       # (3, n2, m1)
        m2 = b2.shape[0]
        y = bd2 @ xb                         # (3, 2 m2, m1)
        return y[:, :m2], b2 @ (net @ d1t), y[:, m2:]

    @staticmethod
    def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
        return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])

    def _check(self, cp: ArrayLike) -> FloatArray:
        cp = np.asarray(cp, dtype=np.float64)
        if cp.shape != (*self.shape, 3):
            raise ShapeError(f"control points: got shape {cp.shape}; need {(*self.shape, 3)}")
        return cp

    def _live(self, *lattices: FloatArray):
        """Faces of non-zero area in any of the lattices, with their nets."""
        for face in self._faces:
            nets = [self._net(cp, face[0], face[1], face[2]) for cp in lattices]
            if all(np.all(n == n[:, :1]) or np.all(n == n[:, :, :1]) for n in nets):
                continue   # one point along a direction: zero area
            yield face, nets

    def volume(self, cp: ArrayLike) -> float:
        """Signed volume of a lattice (mm^3 for mm)."""
        total = 0.0
        for (_, _, _, b1t, d1t, bd2, b2, _, _, wts), (net,) in self._live(self._check(cp)):
            p, s, t = self._fields(net, b1t, d1t, bd2, b2)
            total += float(np.sum(np.einsum("cij,cij->ij", p, self._cross(s, t)) * wts))
        return total

    def volume_and_gradient(self, cp: ArrayLike) -> tuple[float, FloatArray]:
        """Signed volume and its exact gradient with respect to the control points, (n_u, n_v, n_w, 3)."""
        cp = self._check(cp)
        grad = np.zeros(cp.shape)
        total = 0.0
        for ((a, e1, e2), row, nz, b1t, d1t, bd2, b2, b2t, b1, wts), (net,) in self._live(cp):
            p, s, t = self._fields(net, b1t, d1t, bd2, b2)
            f = self._cross(s, t) * wts                                   # (3, m2, m1)
            total += float(np.einsum("cij,cij->", p, f))
            g = (b2t @ f) @ b1                                            # (3, n2, n1)
            # dV/dC_ijk is the flux of B_i B_j B_k (x_s x x_t): three times the weights' 1/3
            view = np.moveaxis(grad, (3, a, e2, e1), (0, 1, 2, 3))
            for r, i in zip(row, nz, strict=True):
                view[:, i] += 3.0 * r * g
        return total, grad

    def cubic(self, cp: ArrayLike, direction: ArrayLike) -> FloatArray:
        """Coefficients ``c`` with ``V(cp + mu direction) = c0 + c1 mu + c2 mu^2 + c3 mu^3`` exactly, (4,)."""
        cp, d = self._check(cp), self._check(direction)
        c = np.zeros(4)
        for (_, _, _, b1t, d1t, bd2, b2, _, _, wts), (n0, n1) in self._live(cp, d):
            p0, s0, t0 = self._fields(n0, b1t, d1t, bd2, b2)
            p1, s1, t1 = self._fields(n1, b1t, d1t, bd2, b2)
            x00, x11 = self._cross(s0, t0), self._cross(s1, t1)
            xm = self._cross(s0, t1) + self._cross(s1, t0)
            c += [np.einsum("cij,cij,ij->", p0, x00, wts),
                  np.einsum("cij,cij,ij->", p1, x00, wts) + np.einsum("cij,cij,ij->", p0, xm, wts),
                  np.einsum("cij,cij,ij->", p0, x11, wts) + np.einsum("cij,cij,ij->", p1, xm, wts),
                  np.einsum("cij,cij,ij->", p1, x11, wts)]
        return c


@dataclass(frozen=True)
class JacobianCertificate:
    """Result of :meth:`BSplineSolid.jacobian_certificate`.

    Attributes
    ----------
    status : str
        ``"positive"``: det J > 0 proven on the whole open solid (on a collapsed
        axis, where det J vanishes by construction, det J / u > 0 is proven);
        ``"negative"``: det J < 0 proven on the whole solid: a left-handed
        (mirrored) parameterisation, which the format forbids like a fold;
        ``"folded"``: a point with det J <= 0 was found (see ``where``) and the
        solid is not negative throughout;
        ``"undecided"``: neither, after the allowed refinements.
    lower_bound : float
        Smallest Bernstein coefficient of det J over all knot spans, divided by
        |mean of det J| (the absolute volume): a scale-free lower bound; > 0 proves positivity.
    min_sampled : float
        Smallest sampled det J divided by |mean of det J| (negative for a left-handed solid).
    where : tuple of float
        Parameters (u, v, w) of the smallest sample.
    refinements : int
        Number of uniform knot-span subdivisions used.
    """

    status: str
    lower_bound: float
    min_sampled: float
    where: tuple[float, float, float]
    refinements: int

    @property
    def positive(self) -> bool:
        return self.status == "positive"


class BSplineSolid:
    """A trivariate tensor-product B-spline solid.

    Parameters
    ----------
    degree : int or sequence of 3 int
        Degree in (u, v, w), each >= 1.
    knots : sequence of 3 array_like
        Knot vector per direction; see :mod:`myosolid._basis` for the open and
        the periodic conventions (a periodic direction holds one period).
    control_points : array_like, shape (n_u, n_v, n_w, 3)
        C order: ``control_points[i, j, k]`` multiplies ``B_i(u) B_j(v) B_k(w)``.
    periodic : bool or sequence of 3 bool, default False
    topology : {"box", "cylinder", "tube"}, optional
        Inferred when omitted: "cylinder" if v is periodic and the u = 0 layer
        collapses to one point per w index, "tube" if v is periodic otherwise,
        "box" if nothing is periodic.

    Examples
    --------
    >>> import myosolid as ms
    >>> s = ms.box((2.0, 3.0, 4.0), shape=(3, 3, 3), degree=2)
    >>> round(s.volume(), 12)
    24.0
    >>> s.evaluate([[0.5, 0.5, 0.5]])
    array([[1. , 1.5, 2. ]])
    >>> ms.BSplineSolid(degree=0, knots=([0, 1],) * 3, control_points=np.zeros((1, 1, 1, 3)))
    Traceback (most recent call last):
    ...
    myosolid._errors.ParameterError: degree in u: got 0; need an integer >= 1
    """

    def __init__(self, degree, knots, control_points: ArrayLike, periodic=False, *, topology: str | None = None,
                 tolerances: Tolerances = DEFAULT_TOLERANCES) -> None:
        degree = as_triple(degree, "degree")
        periodic = tuple(bool(p) for p in as_triple(periodic, "periodic"))
        if not isinstance(knots, (list, tuple)) or len(knots) != 3:
            raise ParameterError("knots: need a sequence of 3 knot vectors (u, v, w)")
        bases = tuple(BSplineBasis(degree[a], knots[a], periodic[a], axis=AXES[a], tolerances=tolerances)
                      for a in range(3))
        cp = self._check_control_points(control_points, bases)
        self._init(bases, cp, topology, tolerances, check=True)

    # ---------------------------------------------------------------- creation
    @staticmethod
    def _check_control_points(control_points, bases) -> FloatArray:
        try:
            cp = np.array(control_points, dtype=np.float64, order="C", copy=True)
        except (TypeError, ValueError):
            raise ShapeError("control points: could not be read as an array of numbers") from None
        if cp.ndim != 4 or cp.shape[3] != 3:
            raise ShapeError(f"control points: got shape {cp.shape}; need (n_u, n_v, n_w, 3)")
        wrong = lattice_mismatch(bases, cp.shape)
        if wrong is not None:
            raise ShapeError(wrong[1], code="LATTICE_SHAPE")
        if not np.all(np.isfinite(cp)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(cp))[0][:3])
            raise ShapeError(f"control points: point {bad} is not finite; need finite coordinates",
                             code="CONTROL_POINT_NOT_FINITE")
        return cp

    def _init(self, bases, cp, topology, tolerances, check: bool) -> None:
        self.bases = bases
        self._cp = cp
        self._cp.flags.writeable = False
        self.tolerances = tolerances
        # Internal interface: data later stages derive from this (immutable) solid and keep with it, by name
        # (e.g. _nesting's inversion start tree); never part of the solid's value.
        self.derived: dict = {}
        if check:
            topology = self._resolve_topology(topology)
        self.topology = topology

    @classmethod
    def from_bases(cls, bases, cp, topology, tolerances=DEFAULT_TOLERANCES, check=False) -> BSplineSolid:
        """The internal interface for building a solid from data already checked: bases built, a lattice of the
        right shape (no copy, no validation unless ``check``). Later stages (fit, deformation, nesting, the
        validator) call it on their own results; anything from outside goes through the constructor."""
        obj = cls.__new__(cls)
        obj._init(tuple(bases), np.ascontiguousarray(cp, dtype=np.float64), topology, tolerances, check)
        return obj

    def _axis_collapsed(self) -> bool:
        spread, scale = axis_spread(self._cp)
        return bool(spread.max() <= self.tolerances.collapse * scale) and self.bases[0].clamped_start

    def _resolve_topology(self, topology: str | None) -> str:
        per = self.periodic
        if topology is None:
            if per[1] and not per[0] and not per[2]:
                return "cylinder" if self._axis_collapsed() else "tube"
            if not any(per):
                return "box"
            raise TopologyError(f"periodic flags {per}: only v may be periodic (cylinder or tube)",
                                code="TOPOLOGY_PERIODIC")
        if topology not in TOPOLOGIES:
            raise ParameterError(f"topology: got {topology!r}; need one of {', '.join(TOPOLOGIES)}")
        if per != TOPOLOGY_PERIODIC[topology]:
            raise TopologyError(f"topology {topology}: got periodic flags {per}; need {TOPOLOGY_PERIODIC[topology]}",
                                code="TOPOLOGY_PERIODIC")
        if topology == "cylinder" and not self._axis_collapsed():
            spread, _ = axis_spread(self._cp)
            k = int(np.argmax(spread))
            raise TopologyError(
                "topology cylinder: the u = 0 layer must collapse to one point per w index (the axis), "
                f"with u clamped at 0; w index {k} is spread by {spread[k]:.3g}", code="AXIS_NOT_COLLAPSED")
        return topology

    def with_control_points(self, control_points: ArrayLike) -> BSplineSolid:
        """A solid with the same bases and topology and new control points (shape checked)."""
        cp = self._check_control_points(control_points, self.bases)
        return BSplineSolid.from_bases(self.bases, cp, self.topology, self.tolerances)

    def reversed(self, axes) -> tuple[BSplineSolid, tuple]:
        """The same solid with the parameters of ``axes`` (indices 0 to 2) run the other way.

        Returns ``(solid, orders)``: ``solid(u', v', w')`` equals this solid where each reversed parameter is
        ``1 - x`` (normalised), exactly (the control points are permuted, none moves); ``orders[a]`` is the
        permutation of axis ``a``'s control points (:meth:`BSplineBasis.reversed`), ``None`` where kept.
        Reversing one or three parameters turns det J's sign: reverse two to stay right-handed.
        """
        bases, cp = list(self.bases), self._cp
        orders: list = [None, None, None]
        for a in sorted(set(int(a) for a in axes)):
            if a not in (0, 1, 2):
                raise ParameterError(f"axes: got {a}; need 0, 1 or 2")
            bases[a], order = self.bases[a].reversed()
            orders[a] = order
            cp = np.take(cp, order, axis=a)
        return BSplineSolid.from_bases(bases, cp, self.topology, self.tolerances), tuple(orders)

    # ---------------------------------------------------------------- accessors
    @property
    def control_points(self) -> FloatArray:
        """Control lattice, shape (n_u, n_v, n_w, 3), read-only."""
        return self._cp

    @property
    def degree(self) -> tuple[int, int, int]:
        return tuple(b.degree for b in self.bases)

    @property
    def knots(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        return tuple(b.knots for b in self.bases)

    @property
    def periodic(self) -> tuple[bool, bool, bool]:
        return tuple(b.periodic for b in self.bases)

    @property
    def shape(self) -> tuple[int, int, int]:
        """Lattice shape (n_u, n_v, n_w)."""
        return tuple(b.n for b in self.bases)

    @property
    def n_control_points(self) -> int:
        return int(np.prod(self.shape))

    def __repr__(self) -> str:
        return (f"BSplineSolid(topology={self.topology!r}, shape={self.shape}, degree={self.degree}, "
                f"periodic={self.periodic})")

    def bounding_box(self) -> FloatArray:
        """Bounding box of the control lattice (encloses the solid), shape (2, 3)."""
        pts = self._cp.reshape(-1, 3)
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    # --------------------------------------------------------------- evaluation
    def _prepare(self, params: ArrayLike) -> tuple[FloatArray, tuple]:
        x = np.asarray(params, dtype=np.float64)
        if x.ndim == 0 or x.shape[-1] != 3:
            raise ShapeError(f"params: got shape {x.shape}; need (..., 3) parameters (u, v, w)")
        lead = x.shape[:-1]
        x = x.reshape(-1, 3)
        out = np.empty_like(x)
        for a, b in enumerate(self.bases):
            out[:, a] = b.prepare(x[:, a])
        return out, lead

    def _kernel_args(self):
        args = []
        for b in self.bases:
            args += [b.unrolled_knots, *b.kernel_tables]
        return args

    @cached_property
    def _cp_ext(self) -> FloatArray:
        """Control lattice padded along periodic directions (for the compiled point kernels)."""
        return np.ascontiguousarray(self._cp[np.ix_(*(b.function_map for b in self.bases))])

    def evaluate(self, params: ArrayLike) -> FloatArray:
        """Points of the solid at parameters.

        Parameters
        ----------
        params : array_like, shape (..., 3)
            (u, v, w) in [0, 1]; a periodic v wraps.

        Returns
        -------
        points : ndarray, shape (..., 3)
        """
        x, lead = self._prepare(params)
        out = np.empty_like(x)
        _kernels.point_kernels(*self.degree)[0](*self._kernel_args(), self._cp_ext, x, out)
        return out.reshape(*lead, 3)

    def derivatives(self, params: ArrayLike, orders) -> FloatArray:
        """Partial derivatives at parameters.

        Parameters
        ----------
        params : array_like, shape (..., 3)
        orders : array_like of int, shape (M, 3)
            Derivative order per direction for each requested partial.

        Returns
        -------
        ders : ndarray, shape (..., M, 3)
        """
        x, lead = self._prepare(params)
        orders = np.ascontiguousarray(np.atleast_2d(orders), dtype=np.int64)
        if orders.ndim != 2 or orders.shape[1] != 3 or np.any(orders < 0):
            raise ParameterError(f"orders: got {orders.tolist()}; need rows of 3 non-negative integers")
        out = np.empty((x.shape[0], orders.shape[0], 3))
        args = []
        for b in self.bases:
            args += [b.unrolled_knots, b.degree, b.function_map]
        _kernels.eval_points_ders(*args, self._cp, x, orders, out)  # type: ignore[call-arg]  # numba Dispatcher stub
        return out.reshape(*lead, orders.shape[0], 3)

    def jacobian(self, params: ArrayLike) -> FloatArray:
        """Jacobian matrices ``J[n, a, b] = d x_a / d param_b``, shape (..., 3, 3)."""
        return self.position_and_jacobian(params)[1]

    def position_and_jacobian(self, params: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Points and Jacobians in one pass: shapes (..., 3) and (..., 3, 3)."""
        x, lead = self._prepare(params)
        out = np.empty((x.shape[0], 4, 3))
        _kernels.point_kernels(*self.degree)[1](*self._kernel_args(), self._cp_ext, x, out)
        return out[:, 0].reshape(*lead, 3), np.swapaxes(out[:, 1:], -1, -2).reshape(*lead, 3, 3)

    def det_jacobian(self, params: ArrayLike) -> FloatArray:
        """det J at parameters, shape (...)."""
        return np.linalg.det(self.jacobian(params))

    def evaluate_grid(self, u: ArrayLike, v: ArrayLike, w: ArrayLike, nderiv=(0, 0, 0)) -> FloatArray:
        """Points (or one partial derivative) on the tensor grid u x v x w.

        Parameters
        ----------
        u, v, w : array_like, 1-D
        nderiv : sequence of 3 int
            Derivative order per direction.

        Returns
        -------
        points : ndarray, shape (len(u), len(v), len(w), 3)
        """
        tu, tv, tw = (b.dense(np.atleast_1d(np.asarray(x, dtype=np.float64)).ravel(), operator.index(d))
                      for b, x, d in zip(self.bases, (u, v, w), nderiv, strict=True))
        return grid_contract(tu, tv, tw, self._cp)

    def jacobian_grid(self, u: ArrayLike, v: ArrayLike, w: ArrayLike) -> FloatArray:
        """Jacobians on the grid u x v x w, shape (len(u), len(v), len(w), 3, 3)."""
        g = [np.atleast_1d(np.asarray(x, dtype=np.float64)).ravel() for x in (u, v, w)]
        t = [[b.dense(x, 0), b.dense(x, 1)] for b, x in zip(self.bases, g, strict=True)]
        cols = [grid_contract(t[0][1], t[1][0], t[2][0], self._cp),
                grid_contract(t[0][0], t[1][1], t[2][0], self._cp),
                grid_contract(t[0][0], t[1][0], t[2][1], self._cp)]
        return np.stack(cols, axis=-1)

    # -------------------------------------------------------------- quadrature
    def _gauss_rule(self, axis: int, order_per_span: int) -> tuple[FloatArray, FloatArray]:
        x, wts, _, _ = self.bases[axis].gauss_table(order_per_span)
        return x, wts

    def volume_rule(self) -> VolumeRule:
        """The exact boundary-flux rule of this solid's lattice (kept with the solid; see :class:`VolumeRule`)."""
        rule = self.derived.get("volume_rule")
        if rule is None:
            rule = self.derived["volume_rule"] = VolumeRule(self.bases)
        return rule

    def signed_volume(self, *, method: str = "boundary") -> float:
        """The integral of det J over [0, 1]^3: the volume, negative for a left-handed parameterisation.

        Parameters
        ----------
        method : {"boundary", "jacobian"}
            ``"boundary"`` (default) integrates the flux ``x . n / 3`` over the
            faces (divergence theorem, :class:`VolumeRule`); ``"jacobian"``
            integrates det J over the volume. Both use ceil(3p/2) Gauss-Legendre
            points per knot span and direction, which integrates their
            polynomials (degree 3p - 1 per direction) exactly; they agree to
            rounding for any solid.
        """
        if method == "jacobian":
            rules = [self.bases[a].gauss_table(math.ceil(3 * p / 2)) for a, p in enumerate(self.degree)]
            det = self._det_grid(rules)
            return float(np.einsum("abc,a,b,c->", det, rules[0][1], rules[1][1], rules[2][1]))
        if method != "boundary":
            raise ParameterError(f"method: got {method!r}; need 'boundary' or 'jacobian'")
        return self.volume_rule().volume(self._cp)

    def _det_grid(self, rules) -> FloatArray:
        tabs = [(r[2], r[3]) for r in rules]
        xu = grid_contract(tabs[0][1], tabs[1][0], tabs[2][0], self._cp)
        xv = grid_contract(tabs[0][0], tabs[1][1], tabs[2][0], self._cp)
        xw = grid_contract(tabs[0][0], tabs[1][0], tabs[2][1], self._cp)
        return np.einsum("...d,...d->...", xu, np.cross(xv, xw))

    def volume(self) -> float:
        """Exact enclosed volume (mm^3 for documents in mm).

        The flux of ``x / 3`` through the boundary faces equals the integral of
        det J (divergence theorem); Gauss-Legendre quadrature with ceil(3p/2)
        points per knot span integrates it exactly (up to rounding). The volume
        is meaningful where the certificate says det J > 0.
        """
        return abs(self.signed_volume())

    def volume_gradient(self) -> FloatArray:
        """Exact gradient of :meth:`signed_volume` with respect to the control points, shape (n_u, n_v, n_w, 3).

        Notes
        -----
        A change of the boundary by ``dx`` changes the volume by the flux of ``dx``
        through it, ``dV = sum_faces  int dx . (x_s x x_t) ds dt``, so
        ``dV / dC_ijk`` is the face integral of ``B_i B_j B_k (x_s x x_t)``;
        interior control points do not change the volume. Integrated with the
        same exact rule as the volume (:class:`VolumeRule`).
        """
        return self.volume_rule().volume_and_gradient(self._cp)[1]

    # ------------------------------------------------------------- certificate
    def jacobian_certificate(self, *, max_refinements: int = 4) -> JacobianCertificate:
        """Prove det J > 0 over the whole solid, or find where it fails.

        On every knot span, det J is a polynomial of degree 3p - 1 per direction.
        It is sampled at Chebyshev-Lobatto nodes and converted exactly to its
        Bernstein coefficients, whose minimum bounds det J from below on the span.
        Spans whose bound is not positive (while no sample is negative) are split
        in two along every direction by exact de Casteljau subdivision of their
        coefficients, up to ``max_refinements`` times, which tightens the bound.
        A negative sample decides (folded): the bound is then reported as it is,
        without subdividing.

        On a collapsed axis (cylinder), det J vanishes at u = 0 by construction;
        the coefficients on the face u = 0 of the spans there are skipped, which
        proves det J / u > 0.

        The pieces are public for incremental certification (``myosolid.FoldMonitor``):
        :meth:`det_bernstein` (coefficients and samples of chosen spans),
        :meth:`bernstein_bounds` (the bound per span, with subdivision),
        :meth:`axis_face_skipped` (the collapsed-axis rule), :meth:`certificate_nodes` and
        :meth:`chebyshev_bernstein` (the sampling rule).
        """
        return self._certify(int(max_refinements))

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def chebyshev_bernstein(q: int) -> tuple[FloatArray, FloatArray]:
        """The certificate's sampling rule for q coefficients per direction (q = 3p), read-only.

        Returns
        -------
        nodes : ndarray, shape (q,)
            The Chebyshev-Lobatto nodes on [0, 1], ``(1 - cos(pi i / (q - 1))) / 2``.
        inverse : ndarray, shape (q, q)
            Inverse of the degree q - 1 Bernstein matrix at the nodes: Bernstein
            coefficients from samples (its norm bounds how rounding is amplified).
        """
        s = 0.5 - 0.5 * np.cos(np.pi * np.arange(q) / (q - 1))  # Chebyshev-Lobatto on [0, 1]
        m = q - 1
        bern = np.array([[math.comb(m, i) * si ** i * (1 - si) ** (m - i) for i in range(q)] for si in s])
        inv = np.linalg.inv(bern)
        s.flags.writeable = inv.flags.writeable = False
        return s, inv

    def certificate_nodes(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Parameters at which the certificate samples det J, per direction.

        Returns
        -------
        nodes : tuple of 3 ndarray, shapes (n_spans_u, 3 p_u), (n_spans_v, 3 p_v), (n_spans_w, 3 p_w)
            Row ``s`` holds the 3p Chebyshev-Lobatto nodes of knot span ``s``
            (both of its ends included), the grid of :meth:`det_bernstein`'s samples.
        """
        out = []
        for b in self.bases:
            s, _ = self.chebyshev_bernstein(3 * b.degree)
            br = b.breakpoints
            out.append(br[:-1, None] + (br[1:] - br[:-1])[:, None] * s)
        return out[0], out[1], out[2]

    @staticmethod
    def span_functions(basis: BSplineBasis) -> np.ndarray:
        """Unrolled index of the first of the ``degree + 1`` basis functions non-zero on each knot span.

        Parameters
        ----------
        basis : BSplineBasis

        Returns
        -------
        first : ndarray of int, shape (n_spans,)
            Span ``s`` (between ``breakpoints[s]`` and ``breakpoints[s + 1]``) is
            spanned by the unrolled functions ``first[s] .. first[s] + degree``,
            whose control points are ``control_points[function_map[first[s] + r]]``
            along that direction (:attr:`BSplineBasis.unrolled_knots` numbering).
        """
        br = basis.breakpoints
        k = np.searchsorted(basis.unrolled_knots, 0.5 * (br[:-1] + br[1:]), side="right") - 1
        return (k - basis.degree).astype(np.int64)

    @staticmethod
    @functools.lru_cache(maxsize=64)
    def _span_tables(basis: BSplineBasis) -> tuple[np.ndarray, FloatArray, FloatArray]:
        """Per span: its first function, and its own p + 1 basis functions and their derivatives at its certificate
        nodes, shapes (n_spans,), (n_spans, 3p, p + 1) twice. Each span's polynomials are evaluated on the span itself,
        its closing node included (where a knot of multiplicity p makes the derivative jump)."""
        p = basis.degree
        s, _ = BSplineSolid.chebyshev_bernstein(3 * p)
        br, t = basis.breakpoints, basis.unrolled_knots
        first = BSplineSolid.span_functions(basis)
        vals = np.empty((br.size - 1, s.size, p + 1))
        ders = np.empty_like(vals)
        d, ndu, a = np.empty((2, p + 1)), np.empty((p + 1, p + 1)), np.empty((2, p + 1))
        left, right = np.empty(p + 1), np.empty(p + 1)
        for i in range(br.size - 1):
            for j, x in enumerate(br[i] + (br[i + 1] - br[i]) * s):
                _kernels.basis_ders(t, p, int(first[i]) + p, float(x), 1, d, ndu, a, left, right)
                vals[i, j], ders[i, j] = d[0], d[1]
        for arr in (first, vals, ders):
            arr.flags.writeable = False
        return first, vals, ders

    def _kinked(self) -> bool:
        """Whether a first derivative jumps at a knot inside the domain (multiplicity >= degree; for a periodic
        direction the seam too): there a span's closing node must come from the span's own polynomial."""
        for b in self.bases:
            t = b.unrolled_knots
            inner = b.breakpoints if b.periodic else b.breakpoints[1:-1]
            if inner.size and np.any((np.abs(t[None, :] - inner[:, None]) <= b.tolerances.knot).sum(axis=1)
                                     >= b.degree):
                return True
        return False

    def _certificate_grid(self) -> tuple[list, FloatArray, FloatArray]:
        """Every span at once: the flat node lists, det J on their tensor grid, the coefficients (n_spans, q...)."""
        q = [3 * p for p in self.degree]  # coefficients per direction
        nodes, inv = [], []
        for b, qa in zip(self.bases, q, strict=True):
            s, iv = self.chebyshev_bernstein(qa)
            br = b.breakpoints
            nodes.append((br[:-1, None] + (br[1:] - br[:-1])[:, None] * s).ravel())
            inv.append(iv)
        nsp = [b.n_spans for b in self.bases]
        if self._kinked():
            # each span's own polynomial (the grid would sample a closing node through the next span)
            spans = np.stack(np.meshgrid(*(np.arange(n) for n in nsp), indexing="ij"), -1).reshape(-1, 3)
            coef, samples = self.det_bernstein(spans)
            det = samples.reshape(*nsp, *q).transpose(0, 3, 1, 4, 2, 5).reshape(*(n * qa for n, qa in zip(nsp, q,
                                                                                                        strict=True)))
            return nodes, det, coef
        # w slabs of spans, so that the temporaries stay near CERTIFICATE_SLAB values (a large solid's whole grid
        # is hundreds of MB, and allocating it costs more than the arithmetic)
        tab = [(b.dense(x, 0), b.dense(x, 1)) for b, x in zip(self.bases, nodes, strict=True)]
        n_uv = len(nodes[0]) * len(nodes[1])
        per = max(1, CERTIFICATE_SLAB // (n_uv * q[2]))
        det = np.empty((len(nodes[0]), len(nodes[1]), len(nodes[2])))
        coef = np.empty((nsp[0], nsp[1], nsp[2], *q))
        for s0 in range(0, nsp[2], per):
            s1 = min(nsp[2], s0 + per)
            rows = slice(s0 * q[2], s1 * q[2])
            bw, dw = tab[2][0][rows], tab[2][1][rows]
            cols = np.flatnonzero(np.any(bw != 0.0, axis=0) | np.any(dw != 0.0, axis=0))
            cp = self._cp[:, :, cols]
            bw, dw = bw[:, cols], dw[:, cols]
            a = grid_contract(tab[0][1], tab[1][0], bw, cp)
            b = grid_contract(tab[0][0], tab[1][1], bw, cp)
            c = grid_contract(tab[0][0], tab[1][0], dw, cp)
            d = _triple(*(np.moveaxis(x, -1, 0) for x in (a, b, c)))
            det[:, :, rows] = d
            cells = d.reshape(nsp[0], q[0], nsp[1], q[1], s1 - s0, q[2])
            k = np.einsum("ia,uavbwc->uvwibc", inv[0], cells, optimize=True)
            k = np.einsum("jb,uvwibc->uvwijc", inv[1], k, optimize=True)
            coef[:, :, s0:s1] = np.einsum("kc,uvwijc->uvwijk", inv[2], k, optimize=True)  # (cells..., q_u, q_v, q_w)
        return nodes, det, coef.reshape(-1, *q)

    def det_bernstein(self, spans: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
        """Bernstein coefficients of det J on knot spans, and det J sampled at the spans' certificate nodes.

        Parameters
        ----------
        spans : array_like of int, shape (S, 3), optional
            Span indices ``(iu, iv, iw)``, each below ``bases[a].n_spans``. By
            default every span, in C order (flat index ``(iu * n_v + iv) * n_w + iw``
            with ``n_a`` the spans per direction), through the grid path of
            :meth:`jacobian_certificate` (:meth:`jacobian_grid` on all nodes).

        Returns
        -------
        coef : ndarray, shape (S, 3 p_u, 3 p_v, 3 p_w)
            ``coef[s, i, j, k]`` multiplies ``B_i(x) B_j(y) B_k(z)``, Bernstein
            polynomials of degree 3p - 1 in the span's local parameters on [0, 1].
        samples : ndarray, shape (S, 3 p_u, 3 p_v, 3 p_w)
            det J at the span's nodes (:meth:`certificate_nodes`).

        Notes
        -----
        On a span det J is one polynomial of degree 3p - 1 per direction, so its
        values at 3p Chebyshev-Lobatto nodes per direction determine it, and the
        inverse Bernstein matrix at the nodes gives its coefficients exactly (to
        rounding). A subset is evaluated span by span: each span's own basis
        polynomials at its nodes, contracted with its (p + 1)^3 control points one
        direction at a time, batched over the spans (about 20 us a span for degree
        (2, 3, 3)). The grid path samples a span's closing node through the next
        span's functions: the same value wherever the first derivatives are
        continuous there (every knot of multiplicity below the degree); a solid
        with a knot where they jump is certified span by span instead.
        """
        q = tuple(3 * p for p in self.degree)
        if spans is None and not self._kinked():
            _, det, coef = self._certificate_grid()
            nsp = [b.n_spans for b in self.bases]
            cells = det.reshape(nsp[0], q[0], nsp[1], q[1], nsp[2], q[2]).transpose(0, 2, 4, 1, 3, 5)
            return coef, np.ascontiguousarray(cells).reshape(-1, *q)
        if spans is None:
            nsp0 = [b.n_spans for b in self.bases]
            spans = np.stack(np.meshgrid(*(np.arange(n) for n in nsp0), indexing="ij"), -1).reshape(-1, 3)
        idx = np.asarray(spans)
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise ParameterError(f"spans: got an array of {idx.dtype}; need integer span indices (iu, iv, iw)")
        idx = idx.astype(np.int64).reshape(-1, 3) if idx.size else np.zeros((0, 3), dtype=np.int64)
        nsp_arr = np.array([b.n_spans for b in self.bases])
        if np.any(idx < 0) or np.any(idx >= nsp_arr):
            bad = idx[np.any((idx < 0) | (idx >= nsp_arr), axis=1)][0]
            raise ParameterError(f"spans: got {tuple(int(x) for x in bad)}; need 0 <= (iu, iv, iw) < "
                                 f"{tuple(int(x) for x in nsp_arr)}")
        n = idx.shape[0]
        if n == 0:
            return np.zeros((0, *q)), np.zeros((0, *q))
        tabs = [self._span_tables(b) for b in self.bases]
        win = [tabs[a][0][idx[:, a]][:, None] + np.arange(self.degree[a] + 1) for a in range(3)]
        lat = self._cp_ext[win[0][:, :, None, None], win[1][:, None, :, None], win[2][:, None, None, :]]
        ni, nj, nk = lat.shape[1:4]
        qu, qv, qw = q
        # u: values and derivatives at once, then the v index in front for the next batched product
        tu = np.concatenate([tabs[0][1][idx[:, 0]], tabs[0][2][idx[:, 0]]], axis=1)     # (S, 2 q_u, I)
        x = np.matmul(tu, lat.reshape(n, ni, -1)).reshape(n, 2 * qu, nj, nk * 3)
        x = np.ascontiguousarray(x.transpose(0, 2, 1, 3))                               # (S, J, 2 q_u, 3 K)
        vv, dv = tabs[1][1][idx[:, 1]], tabs[1][2][idx[:, 1]]
        y = np.matmul(vv, x.reshape(n, nj, -1)).reshape(n, qv, 2, qu, nk, 3)           # Vv (Vu | Du)
        yd = np.matmul(dv, x[:, :, :qu].reshape(n, nj, -1)).reshape(n, qv, qu, nk, 3)  # Dv Vu
        # w last, coordinates leading: z[pair, c, s, k, j, i] for the pairs (Vv Vu), (Vv Du), (Dv Vu)
        z = np.empty((3, 3, n, nk, qv, qu))
        z[0] = y[:, :, 0].transpose(4, 0, 3, 1, 2)
        z[1] = y[:, :, 1].transpose(4, 0, 3, 1, 2)
        z[2] = yd.transpose(4, 0, 3, 1, 2)
        vw, dw = tabs[2][1][idx[:, 2]], tabs[2][2][idx[:, 2]]
        xw = np.matmul(dw, z[0].reshape(3, n, nk, -1))                                  # (3, S, q_w, q_v q_u)
        xuv = np.matmul(vw, z[1:].reshape(2, 3, n, nk, -1))                             # (2, 3, S, q_w, q_v q_u)
        xu, xv = xuv[0], xuv[1]
        det = _triple(xu, xv, xw).reshape(n, qw, qv, qu)                               # det[s, k, j, i]
        inv = [self.chebyshev_bernstein(qa)[1] for qa in q]
        coef = np.matmul(inv[2], det.reshape(n, qw, -1)).reshape(det.shape)
        coef = np.matmul(inv[1], coef) @ inv[0].T
        return (np.ascontiguousarray(coef.transpose(0, 3, 2, 1)),
                np.ascontiguousarray(det.transpose(0, 3, 2, 1)))

    def axis_face_skipped(self, axis_blocks: FloatArray, scale: float) -> bool:
        """The certificate's collapsed-axis rule: whether the u = 0 face coefficients of the axis spans are left out.

        Parameters
        ----------
        axis_blocks : ndarray, shape (S, q_u, q_v, q_w)
            Coefficients (:meth:`det_bernstein`) of every span with ``iu = 0``.
        scale : float
            |mean of det J| (the absolute volume).

        Returns
        -------
        bool
            True for a cylinder whose axis-face coefficients are all within
            ``tolerances.collapse * scale`` (det J vanishes on a collapsed axis);
            the bound then proves det J / u > 0 there.
        """
        return self.topology == "cylinder" and not bool(
            np.any(np.abs(axis_blocks[:, 0]) > self.tolerances.collapse * scale))

    def require_finite(self) -> None:
        """Refuse a lattice with a non-finite control point (``CONTROL_POINT_NOT_FINITE``): internal results
        built without the constructor's checks pass here before a certificate could call them positive."""
        if not np.all(np.isfinite(self._cp)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(self._cp))[0][:3])
            raise ShapeError(f"control points: point {bad} is not finite; need finite coordinates",
                             code="CONTROL_POINT_NOT_FINITE")

    def _certify(self, max_depth: int) -> JacobianCertificate:
        self.require_finite()
        nodes, det, blocks = self._certificate_grid()
        mean = self.signed_volume()
        scale = abs(mean) or 1.0
        nsp = [b.n_spans for b in self.bases]
        sample_mask = np.ones(det.shape, dtype=bool)
        cyl = self.topology == "cylinder"
        if cyl:
            sample_mask[0] = False  # det J = 0 on the axis itself
        masked = np.where(sample_mask, det, np.inf)
        idx = np.unravel_index(int(np.argmin(masked)), det.shape)
        where = (float(nodes[0][idx[0]]), float(nodes[1][idx[1]]), float(nodes[2][idx[2]]))
        min_sampled = float(masked[idx]) / scale
        on_axis = (np.arange(len(blocks)) // (nsp[1] * nsp[2])) == 0
        on_axis &= self.axis_face_skipped(blocks[on_axis], scale)   # not actually collapsed: nothing to skip
        # a negative sample already decides: the bound is then only reported, without subdividing for it
        low, open_, depth, _ = self.bernstein_bounds(blocks, on_axis,
                                                     max_refinements=0 if min_sampled <= 0.0 else max_depth)
        lower, undecided = float(low.min()) / scale, bool(open_.any())
        if min_sampled <= 0.0:
            status = "folded"
            if mean < 0.0:   # left-handed throughout, or folded? The certificate of -det J decides.
                upper, open_neg, _, _ = self.bernstein_bounds(-blocks, on_axis, max_refinements=max_depth)
                if float(upper.min()) / scale > 0.0 and not open_neg.any():
                    status = "negative"
        elif not undecided:
            status = "positive"
        else:
            status = "undecided"
        return JacobianCertificate(status, lower, min_sampled, where, depth)

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def _halves(q: int) -> tuple[FloatArray, FloatArray]:
        """De Casteljau at 1/2 for q Bernstein coefficients: the matrices giving the left and the right half's."""
        left = np.array([[math.comb(i, j) / 2.0 ** i if j <= i else 0.0 for j in range(q)] for i in range(q)])
        left.flags.writeable = False
        return left, left[::-1, ::-1]

    @staticmethod
    def bernstein_bounds(blocks: ArrayLike, skip_face: ArrayLike | None = None, *, max_refinements: int = 4,
                         budget: int = 8_000_000) -> tuple[FloatArray, np.ndarray, int, FloatArray]:
        """Lower bound of one polynomial per block from its Bernstein coefficients, subdividing the undecided.

        Parameters
        ----------
        blocks : array_like, shape (S, q_u, q_v, q_w)
            Bernstein coefficients (:meth:`det_bernstein`) of one polynomial per block (a knot span).
        skip_face : array_like of bool, shape (S,), optional
            Blocks whose coefficients on the face u = 0 are left out (a collapsed
            axis, :meth:`axis_face_skipped`), and so are those of their children on that face.
        max_refinements : int, default 4
            Most levels of subdivision.
        budget : int, default 8_000_000
            A level is subdivided only while it holds at most this many coefficients
            (8 children of each undecided block): the bound on the work of one call.

        Returns
        -------
        lower : ndarray, shape (S,)
            Per block, the smallest coefficient of its final sub-blocks: det J >= lower
            on the block (det J / u where the face is skipped); > 0 proves positivity.
        undecided : ndarray of bool, shape (S,)
            Blocks with a sub-block whose bound is still <= 0 after the subdivisions.
        depth : int
            Levels of subdivision used (the same for every block).
        where : ndarray, shape (S, 3)
            Local parameters in [0, 1]^3 of the block of the smallest coefficient
            (its Greville point ``i / (q - 1)`` in the sub-block holding it).

        Notes
        -----
        Each level splits every undecided block (bound <= 0) in two along every
        direction at 1/2, by exact de Casteljau subdivision of its coefficients; a
        child's coefficients are convex combinations of its parent's, so its bound
        is never worse. A child remembers the block it came from, and the blocks'
        bounds are the minima over their descendants.

        Examples
        --------
        >>> c = np.ones((1, 3, 3, 3)); c[0, 1, 1, 1] = -0.1   # positive, but not proven at level 0
        >>> low, open_, depth, _ = BSplineSolid.bernstein_bounds(c, max_refinements=0)
        >>> float(low[0]), bool(open_[0]), depth
        (-0.1, True, 0)
        >>> low, open_, depth, where = BSplineSolid.bernstein_bounds(c)
        >>> bool(low[0] > 0), bool(open_[0]), depth
        (True, False, 1)
        """
        blocks = np.asarray(blocks, dtype=np.float64)
        n, q = blocks.shape[0], blocks.shape[1:]
        ax = np.zeros(n, dtype=bool) if skip_face is None else np.asarray(skip_face, dtype=bool).reshape(n)
        if n == 0:
            return np.zeros(0), np.zeros(0, dtype=bool), 0, np.zeros((0, 3))
        splits = [BSplineSolid._halves(qa) for qa in q]

        face = int(np.prod(q[1:]))        # a block's first `face` coefficients (flattened) lie on its u = 0 face

        def bounds(bl, ax):
            flat = bl.reshape(len(bl), -1)
            arg = flat.argmin(axis=1)
            skip = np.flatnonzero(ax)         # the face skipped: the smallest of the rest (no copy of the blocks)
            arg[skip] = face + flat[skip, face:].argmin(axis=1)
            return flat[np.arange(len(bl)), arg], arg

        parent, origin, size = np.arange(n), np.zeros((n, 3)), 1.0
        low, arg = bounds(blocks, ax)
        todo = low <= 0.0
        final = [(parent[~todo], low[~todo], arg[~todo], origin[~todo], np.full(int((~todo).sum()), size))]
        depth = 0
        while np.any(todo) and depth < max_refinements and int(todo.sum()) * 8 * int(np.prod(q)) <= budget:
            depth += 1
            size /= 2.0
            bl, bax, bpar, borg = blocks[todo], ax[todo], parent[todo], origin[todo]
            kids, kax, kpar, korg = [], [], [], []
            for su in (0, 1):
                x = np.einsum("ia,nabc->nibc", splits[0][su], bl)
                for sv in (0, 1):
                    y = np.einsum("jb,nibc->nijc", splits[1][sv], x)
                    for sw in (0, 1):
                        kids.append(np.einsum("kc,nijc->nijk", splits[2][sw], y))
                        kax.append(bax & (su == 0))
                        kpar.append(bpar)
                        korg.append(borg + size * np.array([su, sv, sw], dtype=np.float64))
            blocks, ax = np.concatenate(kids), np.concatenate(kax)
            parent, origin = np.concatenate(kpar), np.concatenate(korg)
            low, arg = bounds(blocks, ax)
            todo = low <= 0.0
            final.append((parent[~todo], low[~todo], arg[~todo], origin[~todo], np.full(int((~todo).sum()), size)))
        final.append((parent[todo], low[todo], arg[todo], origin[todo], np.full(int(todo.sum()), size)))
        par, lows, args, orgs, sizes = (np.concatenate(col) for col in zip(*final, strict=True))
        order = np.lexsort((lows, par))                      # by block, smallest bound first
        best = order[np.concatenate([[True], par[order][1:] != par[order][:-1]])]
        lower, where = np.empty(n), np.empty((n, 3))
        lower[par[best]] = lows[best]
        ijk = np.stack(np.unravel_index(args[best], q), axis=-1) / (np.array(q, dtype=np.float64) - 1.0)
        where[par[best]] = orgs[best] + sizes[best, None] * ijk
        undecided = np.zeros(n, dtype=bool)
        undecided[parent[todo]] = True
        return lower, undecided, depth, where

    def invert(self, points: ArrayLike, *, tol: float | None = None) -> tuple[FloatArray, np.ndarray]:
        """Parameters of points inside the solid: ``(params (N, 3), converged (N,))``.

        A KD-tree start on a parameter grid, then damped Newton (Levenberg-Marquardt);
        points outside are flagged (``converged`` False), not forced. See
        :func:`myosolid._nesting.invert`.
        """
        from ._nesting import invert
        return invert(self, points, tol=tol)

    # ------------------------------------------------------ curves and surfaces
    def isocurve(self, axis, at: tuple[float, float]) -> BSplineCurve:
        """The exact iso-parametric curve along ``axis`` with the other two parameters fixed.

        ``at`` gives the two fixed parameters in (u, v, w) order without ``axis``.
        A fibre is ``isocurve("w", (u, v))``.
        """
        a = _axis_index(axis)
        others = [o for o in range(3) if o != a]
        weights = [self.bases[o].dense(np.atleast_1d(float(x)))[0] for o, x in zip(others, at, strict=True)]
        cp = np.moveaxis(self._cp, a, 0)  # (n_a, n_o1, n_o2, 3)
        ccp = np.einsum("aijd,i,j->ad", cp, weights[0], weights[1])
        return BSplineCurve(self.bases[a], ccp)

    def fibre(self, u: float, v: float) -> BSplineCurve:
        """The fibre through (u, v): the exact curve along w."""
        return self.isocurve("w", (u, v))

    def isosurface(self, axis, value: float) -> BSplineSurface:
        """The exact iso-parametric surface ``axis = value``; its parameters are the other two in order."""
        a = _axis_index(axis)
        wts = self.bases[a].dense(np.atleast_1d(float(value)))[0]
        cp = np.tensordot(wts, np.moveaxis(self._cp, a, 0), axes=(0, 0))
        others = tuple(self.bases[o] for o in range(3) if o != a)
        return BSplineSurface(others, cp)

    def boundary_faces(self) -> tuple[str, ...]:
        """Names of the faces that bound the solid: "u0", "u1", "v0", "v1", "w0", "w1".

        A box has all six; a cylinder u1, w0, w1 (u0 is the axis, v is closed); a
        tube u0, u1, w0, w1.
        """
        return {"box": ("u0", "u1", "v0", "v1", "w0", "w1"),
                "cylinder": ("u1", "w0", "w1"),
                "tube": ("u0", "u1", "w0", "w1")}[self.topology]

    def boundary_surface(self, face: str) -> BSplineSurface:
        """The exact boundary surface of a face (see :meth:`boundary_faces`)."""
        if face not in ("u0", "u1", "v0", "v1", "w0", "w1"):
            raise ParameterError(f"face: got {face!r}; need one of u0, u1, v0, v1, w0, w1")
        return self.isosurface(face[0], float(face[1]))

    def boundary_normals(self, face: str, st: ArrayLike) -> FloatArray:
        """Exact outward unit normals of a boundary face at its parameters (s, t), shape (N, 3)."""
        n = self.boundary_surface(face).normals(st)
        # The surface parameters are the other two in cyclic order for u and w, reversed for v.
        outward = {"u1": 1, "u0": -1, "v1": -1, "v0": 1, "w1": 1, "w0": -1}[face]
        return n * outward * (1.0 if self.signed_volume() >= 0 else -1.0)

    def boundary_mesh(self, resolution=32):
        """Closed, watertight triangle mesh of the boundary (a ``trimesh.Trimesh``).

        Parameters
        ----------
        resolution : int or sequence of 3 int
            Segments along u, v and w. The periodic seam and the collapsed axis
            carry no duplicate vertices; triangles wind outward.
        """
        from ._tessellate import BoundaryTessellation
        return BoundaryTessellation(self, resolution).mesh()

    # ------------------------------------------------------------- refinement
    def _transformed_axis(self, axis: int, new_basis: BSplineBasis, lo: float = 0.0, hi: float = 1.0,
                          topology: str | None = None) -> BSplineSolid:
        a = transfer_matrix(self.bases[axis], new_basis, lo=lo, hi=hi, tolerances=self.tolerances)
        cp = np.moveaxis(np.tensordot(a, np.moveaxis(self._cp, axis, 0), axes=(1, 0)), 0, axis)
        bases = list(self.bases)
        bases[axis] = new_basis
        return BSplineSolid.from_bases(bases, np.ascontiguousarray(cp), topology or self.topology,
                                        self.tolerances)

    def insert_knots(self, axis, values: ArrayLike) -> BSplineSolid:
        """Exact knot insertion: the same solid with more control points along ``axis``.

        ``values`` are normalised parameters in [0, 1].
        """
        a = _axis_index(axis)
        return self._transformed_axis(a, self.bases[a].with_knots_inserted(values))

    def elevate_degree(self, axis, times: int = 1) -> BSplineSolid:
        """Exact degree elevation along ``axis``: the same solid at degree + times."""
        a = _axis_index(axis)
        return self._transformed_axis(a, self.bases[a].elevated(times))

    def refined(self, splits: int = 2) -> BSplineSolid:
        """Split every knot span into ``splits`` equal parts in every direction (exact)."""
        solid = self
        for a in range(3):
            br = solid.bases[a].breakpoints
            new = (br[:-1, None] + (br[1:] - br[:-1])[:, None] * (np.arange(1, splits) / splits)).ravel()
            solid = solid.insert_knots(a, new)
        return solid

    def subvolume(self, u=(0.0, 1.0), v=(0.0, 1.0), w=(0.0, 1.0)) -> BSplineSolid:
        """The part of the solid over a parameter box, re-parameterised to [0, 1]^3 (exact).

        A direction restricted to less than its whole range becomes clamped and
        open; a periodic direction asked for (0, 1) stays periodic.
        """
        solid = self
        ranges = (u, v, w)
        topo = self.topology
        for a in range(3):
            lo, hi = (float(x) for x in ranges[a])
            if (lo, hi) == (0.0, 1.0):
                continue
            b = solid.bases[a]
            if a == 0 and lo > 0.0 and topo == "cylinder":
                topo = "tube"
            if a == 1 and b.periodic:
                topo = "box"
            solid = solid._transformed_axis(a, b.restricted(lo, hi), lo, hi, topology=topo)
        return solid

    # ------------------------------------------------------------------ affine
    def transformed(self, matrix: ArrayLike | None = None, offset: ArrayLike | None = None) -> BSplineSolid:
        """The affine image ``x -> matrix @ x + offset`` (exact: applied to the control points)."""
        a = np.eye(3) if matrix is None else np.asarray(matrix, dtype=np.float64)
        b = np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64)
        if a.shape == (4, 4):
            a, b = a[:3, :3], a[:3, 3] + b
        if a.shape != (3, 3) or b.shape != (3,):
            raise ShapeError(f"affine transform: got matrix {a.shape} and offset {b.shape}; need (3, 3) or (4, 4) "
                             "and (3,)")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ShapeError("affine transform: need finite numbers")
        cp = self._cp @ a.T + b
        return BSplineSolid.from_bases(self.bases, cp, self.topology, self.tolerances)
