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

__all__ = ["as_triple", "sample_residual", "lattice_mismatch", "TOPOLOGY_PERIODIC", "BSplineSolid",
           "JacobianCertificate", "TOPOLOGIES", "AXES", "grid_contract"]

AXES = ("u", "v", "w")
TOPOLOGIES = ("box", "cylinder", "tube")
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
    scale = float(np.ptp(cp.reshape(-1, 3), axis=0).max()) or 1.0
    return np.linalg.norm(cp[0] - cp[0, :1], axis=-1).max(axis=0), scale


def sample_residual(solid: BSplineSolid, params, points) -> tuple[float, float]:
    """How far a solid misses points it was fitted through (spec ``#samples``, one rule for the validator's
    ``SAMPLE_RESIDUAL`` and the fit report): the largest Euclidean distance ``|V(params[n]) - points[n]|`` in
    mm, and that over the diagonal of the control lattice's bounding box."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    res = float(np.linalg.norm(solid.evaluate(params) - pts, axis=1).max()) if pts.size else 0.0
    diag = float(np.linalg.norm(np.diff(solid.bounding_box(), axis=0))) or 1.0
    return res, res / diag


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

    def _flux_faces(self):
        """Faces whose flux makes up the volume: both ends of every non-periodic direction.

        A collapsed face (the axis of a cylinder) has zero area and adds nothing, so
        it is included without harm; a periodic direction has no faces.
        """
        for a in range(3):
            if not self.bases[a].periodic:
                yield a, 0
                yield a, 1

    def _face_terms(self, a: int, side: int):
        """Tables and exact rule of face (a, side): yields position and tangent grids and the weights."""
        e1, e2 = (a + 1) % 3, (a + 2) % 3
        m1, m2 = (math.ceil(3 * self.degree[e] / 2) for e in (e1, e2))
        x1, w1, b1, d1 = self.bases[e1].gauss_table(m1)
        x2, w2, b2, d2 = self.bases[e2].gauss_table(m2)
        row = self.bases[a].row(float(side))
        # Face lattice S[j, k] = sum_i B_i(side) C_i.. in (e1, e2) order.
        lat = np.moveaxis(self._cp, (a, e1, e2), (0, 1, 2))
        face = np.tensordot(row[0], lat, axes=(0, 0))                 # (n_e1, n_e2, 3)
        return (b1, d1, w1), (b2, d2, w2), face, row[0]

    def signed_volume(self, *, method: str = "boundary") -> float:
        """The integral of det J over [0, 1]^3: the volume, negative for a left-handed parameterisation.

        Parameters
        ----------
        method : {"boundary", "jacobian"}
            ``"boundary"`` (default) integrates the flux ``x . n / 3`` over the
            faces (divergence theorem); ``"jacobian"`` integrates det J over the
            volume. Both use ceil(3p/2) Gauss-Legendre points per knot span and
            direction, which integrates their polynomials (degree 3p - 1 per
            direction) exactly; they agree to rounding for any solid.
        """
        if method == "jacobian":
            rules = [self.bases[a].gauss_table(math.ceil(3 * p / 2)) for a, p in enumerate(self.degree)]
            det = self._det_grid(rules)
            return float(np.einsum("abc,a,b,c->", det, rules[0][1], rules[1][1], rules[2][1]))
        if method != "boundary":
            raise ParameterError(f"method: got {method!r}; need 'boundary' or 'jacobian'")
        total = 0.0
        for a, side in self._flux_faces():
            (b1, d1, w1), (b2, d2, w2), face, _ = self._face_terms(a, side)
            p = np.einsum("aj,bk,jkd->abd", b1, b2, face, optimize=True)
            t1 = np.einsum("aj,bk,jkd->abd", d1, b2, face, optimize=True)
            t2 = np.einsum("aj,bk,jkd->abd", b1, d2, face, optimize=True)
            flux = np.einsum("abd,abd->ab", p, np.cross(t1, t2))
            total += (1.0 if side else -1.0) * float(w1 @ flux @ w2)
        return total / 3.0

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
        same exact rule as the volume.
        """
        grad = np.zeros(self._cp.shape)
        for a, side in self._flux_faces():
            e1, e2 = (a + 1) % 3, (a + 2) % 3
            (b1, d1, w1), (b2, d2, w2), face, row = self._face_terms(a, side)
            t1 = np.einsum("aj,bk,jkd->abd", d1, b2, face, optimize=True)
            t2 = np.einsum("aj,bk,jkd->abd", b1, d2, face, optimize=True)
            f = np.cross(t1, t2) * np.outer(w1, w2)[..., None] * (1.0 if side else -1.0)
            g_face = np.einsum("aj,bk,abd->jkd", b1, b2, f, optimize=True)   # (n_e1, n_e2, 3)
            contrib = np.einsum("i,jkd->ijkd", row, g_face)                   # (n_a, n_e1, n_e2, 3)
            grad += np.moveaxis(contrib, (0, 1, 2), (a, e1, e2))
        return grad

    # ------------------------------------------------------------- certificate
    def jacobian_certificate(self, *, max_refinements: int = 4) -> JacobianCertificate:
        """Prove det J > 0 over the whole solid, or find where it fails.

        On every knot span, det J is a polynomial of degree 3p - 1 per direction.
        It is sampled at Chebyshev-Lobatto nodes and converted exactly to its
        Bernstein coefficients, whose minimum bounds det J from below on the span.
        Spans whose bound is not positive (while no sample is negative) are split
        in two along every direction by exact de Casteljau subdivision of their
        coefficients, up to ``max_refinements`` times, which tightens the bound.

        On a collapsed axis (cylinder), det J vanishes at u = 0 by construction;
        the coefficients on the face u = 0 of the spans there are skipped, which
        proves det J / u > 0.
        """
        return self._certify(int(max_refinements))

    def _certify(self, max_depth: int) -> JacobianCertificate:
        q = [3 * p for p in self.degree]  # coefficients per direction
        nodes, inv = [], []
        for b, qa in zip(self.bases, q, strict=True):
            br = b.breakpoints
            s = 0.5 - 0.5 * np.cos(np.pi * np.arange(qa) / (qa - 1))  # Chebyshev-Lobatto on [0, 1]
            nodes.append((br[:-1, None] + (br[1:] - br[:-1])[:, None] * s).ravel())
            m = qa - 1
            bern = np.array([[math.comb(m, i) * si ** i * (1 - si) ** (m - i) for i in range(qa)] for si in s])
            inv.append(np.linalg.inv(bern))
        J = self.jacobian_grid(*nodes)
        det = np.einsum("...d,...d->...", J[..., 0], np.cross(J[..., 1], J[..., 2]))
        mean = self.signed_volume()
        scale = abs(mean) or 1.0
        nsp = [b.n_spans for b in self.bases]
        cells = det.reshape(nsp[0], q[0], nsp[1], q[1], nsp[2], q[2])
        coef = np.einsum("ia,uavbwc->uvwibc", inv[0], cells, optimize=True)
        coef = np.einsum("jb,uvwibc->uvwijc", inv[1], coef, optimize=True)
        coef = np.einsum("kc,uvwijc->uvwijk", inv[2], coef, optimize=True)   # (cells..., q_u, q_v, q_w)
        sample_mask = np.ones(det.shape, dtype=bool)
        cyl = self.topology == "cylinder"
        if cyl:
            sample_mask[0] = False  # det J = 0 on the axis itself
        masked = np.where(sample_mask, det, np.inf)
        idx = np.unravel_index(int(np.argmin(masked)), det.shape)
        where = (float(nodes[0][idx[0]]), float(nodes[1][idx[1]]), float(nodes[2][idx[2]]))
        min_sampled = float(masked[idx]) / scale
        blocks = coef.reshape(-1, *q)
        on_axis = np.zeros(len(blocks), dtype=bool)
        if cyl:
            on_axis = (np.arange(len(blocks)) // (nsp[1] * nsp[2])) == 0
            if np.any(np.abs(blocks[on_axis][:, 0]) > self.tolerances.collapse * scale):
                on_axis[:] = False  # not actually collapsed: nothing to skip
        lower, undecided, depth = self._bound_blocks(blocks, on_axis, scale, q, max_depth)
        if min_sampled <= 0.0:
            status = "folded"
            if mean < 0.0:   # left-handed throughout, or folded? The certificate of -det J decides.
                upper, open_, _ = self._bound_blocks(-blocks, on_axis, scale, q, max_depth)
                if upper > 0.0 and not open_:
                    status = "negative"
        elif not undecided:
            status = "positive"
        else:
            status = "undecided"
        return JacobianCertificate(status, lower, min_sampled, where, depth)

    @staticmethod
    def _bound_blocks(blocks, on_axis, scale, q, max_depth):
        """Smallest Bernstein bound over the cells, subdividing the undecided ones (de Casteljau at 1/2)."""
        splits = []
        for qa in q:
            left = np.array([[math.comb(i, j) / 2.0 ** i if j <= i else 0.0 for j in range(qa)] for i in range(qa)])
            right = left[::-1, ::-1]
            splits.append((left, right))

        def bounds(bl, ax):
            low = bl.reshape(len(bl), -1).min(axis=1)
            if np.any(ax):
                low[ax] = bl[ax][:, 1:].reshape(int(ax.sum()), -1).min(axis=1)
            return low

        low = bounds(blocks, on_axis)
        todo = low <= 0.0
        final = [low[~todo]]          # bounds of the cells decided so far
        depth = 0
        while np.any(todo) and depth < max_depth and int(todo.sum()) * 8 * int(np.prod(q)) <= 8_000_000:
            depth += 1
            bl, ax = blocks[todo], on_axis[todo]
            kids, kax = [], []
            for su in (0, 1):
                x = np.einsum("ia,nabc->nibc", splits[0][su], bl)
                for sv in (0, 1):
                    y = np.einsum("jb,nibc->nijc", splits[1][sv], x)
                    for sw in (0, 1):
                        kids.append(np.einsum("kc,nijc->nijk", splits[2][sw], y))
                        kax.append(ax & (su == 0))
            blocks, on_axis = np.concatenate(kids), np.concatenate(kax)
            low = bounds(blocks, on_axis)
            todo = low <= 0.0
            final.append(low[~todo])
        final.append(low[todo])
        worst = float(np.concatenate(final).min()) / scale
        undecided = bool(np.any(todo))
        return worst, undecided, depth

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
