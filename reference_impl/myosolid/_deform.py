"""Deformation: volume-preserving change of control points and a viscoelastic network on the samples.

* :func:`preserve_volume` projects a deformed lattice onto the set of lattices
  with a given exact volume, as close as possible in least squares (the
  original method's volume-conserving deformation): the volume is a cubic
  polynomial in the control points with an exact gradient, so a sequential
  quadratic programme on the one constraint converges in a few iterations.
* :class:`ViscoelasticNetwork` joins the fit's samples by Kelvin-Voigt units
  (spring and damper in parallel) along lattice neighbours and diagonals, with
  masses at the samples, fixed (or driven) samples for attachments and external
  forces. It steps backward Euler by projective dynamics, whose global matrix is
  factorised once and reused while dt, the material and the fixed set stay,
  keeps the volume of the refitted solid as a constraint that never moves a
  fixed sample, and refits the control points with the fit's kept factors.
"""

from __future__ import annotations

import itertools
import operator
import sys
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.csgraph

from ._errors import MyosolidError, ParameterError, ShapeError
from ._fit import Fit
from ._kernels import banded_cholesky_solve, unit_projections
from ._solid import BSplineSolid, VolumeRule, axis_spread
from ._typing import ArrayLike, FloatArray

__all__ = ["preserve_volume", "VolumeProjection", "ViscoelasticNetwork", "progress_printer"]


@dataclass(frozen=True)
class VolumeProjection:
    """Details of a :func:`preserve_volume` call: iterations, target and reached volume, change made (mm)."""

    iterations: int
    target_volume: float
    volume: float
    relative_error: float
    rms_change_mm: float


def preserve_volume(solid: BSplineSolid, control_points: ArrayLike | None = None, *, target: float | None = None,
                    fixed: ArrayLike | None = None, tol: float = 1e-12, max_iter: int = 20,
                    full_output: bool = False):
    """The solid closest to the given control points whose exact volume equals a target.

    Parameters
    ----------
    solid : BSplineSolid
        Supplies the lattice and, without ``target``, the volume to keep.
    control_points : array_like, shape (n_u, n_v, n_w, 3), optional
        The deformed lattice (default: the solid's own).
    target : float, optional
        Volume to reach, mm^3 (default: the volume of ``solid``).
    fixed : array_like of bool, shape (n_u, n_v, n_w), optional
        Control points that must not move (attachments).
    tol : float
        Relative volume error to reach.
    full_output : bool
        Also return a :class:`VolumeProjection`.

    Returns
    -------
    BSplineSolid (and VolumeProjection)

    Notes
    -----
    Minimises ``||C - C0||^2`` subject to ``V(C) = T``. Each step solves the
    problem with the constraint linearised at the current lattice,
    ``C = C0 + mu g`` with ``g = dV/dC`` (masked where fixed); ``mu`` follows from
    the linear constraint. On a cylinder the axis copies of one w index move as
    one point (the gradient is averaged over them), so the axis stays collapsed.
    """
    c0 = np.array(solid.control_points if control_points is None else control_points, dtype=np.float64)
    if c0.shape != solid.control_points.shape:
        raise ShapeError(f"control points: got shape {c0.shape}; need {solid.control_points.shape}")
    if not np.all(np.isfinite(c0)):
        raise ShapeError("control points: need finite coordinates")
    t = solid.signed_volume() if target is None else float(target) * np.sign(solid.signed_volume() or 1.0)
    if not np.isfinite(t) or t == 0:
        raise ParameterError(f"target: got {target}; need a finite, non-zero volume")
    free = np.ones(solid.shape, dtype=bool)
    if fixed is not None:
        fixed = np.asarray(fixed, dtype=bool)
        if fixed.shape != solid.shape:
            raise ShapeError(f"fixed: got shape {fixed.shape}; need {solid.shape}")
        free &= ~fixed
    cyl = solid.topology == "cylinder"
    spread, scale = axis_spread(c0) if cyl else (np.zeros(1), 1.0)
    if spread.max() > solid.tolerances.collapse * scale:
        raise ShapeError("control points: the cylinder's axis layer (u = 0) must stay collapsed")
    x = c0.copy()
    rule = solid.volume_rule()
    it = 0
    vol = rule.volume(x)
    for _ in range(max_iter):
        it += 1
        v, g = rule.volume_and_gradient(x)
        g = g * free[..., None]
        if cyl:
            g[0] = g[0].mean(axis=0, keepdims=True)  # the axis moves as one point per w
        # x = c0 + mu g, with V(x_k) + g . (x - x_k) = t
        # (with the axis gradient averaged and broadcast, g . g equals the full gradient dotted with g)
        gg = float(np.vdot(g, g))
        if gg == 0:
            raise MyosolidError("the volume does not depend on the free control points; free some boundary points",
                                code="VOLUME_NOT_ADJUSTABLE")
        mu = (t - v - float(np.vdot(g, c0 - x))) / gg
        x = c0 + mu * g
        vol = rule.volume(x)
        if abs(vol - t) / abs(t) <= tol:
            break
    result = BSplineSolid.from_bases(solid.bases, np.ascontiguousarray(x), solid.topology)
    if not full_output:
        return result
    info = VolumeProjection(it, abs(t), abs(vol), abs(vol - t) / abs(t), float(np.sqrt(np.mean((x - c0) ** 2))))
    return result, info


def progress_printer(progress, total: int, what: str):
    """A per-step callback from ``progress``: True prints ``what step/total`` to stderr about once a second
    (and at the end), a callable receives each message, False or None is silent."""
    if not progress:
        return lambda n: None
    say = progress if callable(progress) else (lambda m: print(m, file=sys.stderr, flush=True))
    start = time.perf_counter()
    last = [start]

    def tick(n: int) -> None:
        now = time.perf_counter()
        if n + 1 == total or now - last[0] >= 1.0:
            last[0] = now
            rate = (n + 1) / max(now - start, 1e-9)
            say(f"{what} {n + 1}/{total} ({now - start:.1f} s, {rate:.0f}/s)")
    return tick


@dataclass
class _System:
    """The prefactored global matrix of one (dt, topology, stiffness, damping, mass, fixed set)."""

    key: tuple
    free: np.ndarray
    fixed: np.ndarray
    perm: np.ndarray
    factor: np.ndarray
    coupling: scipy.sparse.csr_array
    inertia: np.ndarray


class ViscoelasticNetwork:
    """Kelvin-Voigt units between the fit's samples, stepped by projective dynamics with one kept factorisation.

    Parameters
    ----------
    fit : Fit
        The lattice's factorised fit (samples at the basis maxima).
    sample_points : array_like, shape (N, 3)
        Rest positions of the samples (mm); the network is at rest there.
    stiffness, damping : float or array_like
        Per unit (spring N/mm and damper N s/mm), broadcast over :attr:`units`.
    mass : float or array_like
        Per node, broadcast over the nodes: tonnes with mm, N and s (their
        consistent mass unit; :class:`~myosolid.Animation` lumps the solid's
        physical mass by default).
    diagonals : bool
        Add face and body diagonals of each lattice cell to the neighbours.
    iterations : int
        Local/global iterations per step (see :meth:`step`).

    Attributes
    ----------
    units : ndarray of int, shape (E, 2)
        Node pairs joined by a unit. Nodes are the distinct samples (a
        cylinder's axis samples of one w index are one node).
    rest_lengths : ndarray, shape (E,)
    x, v : ndarray, shape (n_nodes, 3)
        Positions and velocities.
    factorisations : int
        How many times the global matrix was factorised (once per dt, fixed set
        and material; a test and the benchmark read it).

    Notes
    -----
    A backward-Euler step minimises the incremental potential
    ``|x - y|_M^2 / (2 dt^2) + sum_e k_e/2 (|d_e| - l_e)^2 + c_e/(2 dt) ((d_e - d_e^0) . n_e)^2 - f . x``
    over the free nodes, with ``y = x^0 + dt v^0`` and ``d_e`` the unit's
    vector. Projective dynamics (Liu et al. 2013, Bouaziz et al. 2014) writes
    each unit's terms as a distance to a projection (the spring to its rest
    length along ``n_e``; the damper to no stretching since the step began) and
    alternates the projections (local) with one linear solve (global), whose
    matrix ``M / dt^2 + A^T diag(k + c / dt) A`` is the same in x, y and z and
    constant while dt, the material and the fixed set are: it is Cholesky
    factorised once (banded, in the narrowest of the lattice orders and reverse
    Cuthill-McKee) and reused. For the springs every iteration lowers the
    potential (projective dynamics' guarantee); the damper's projection uses the
    unit's current direction, so for it this is checked rather than proved (the
    tests: energy never rises with damping; a stiff network stays bounded at a
    dt where explicit Euler diverges).
    """

    def __init__(self, fit: Fit, sample_points: ArrayLike, *, stiffness=1.0, damping=0.1, mass=1.0,
                 diagonals: bool = True, iterations: int = 3) -> None:
        pts = np.asarray(sample_points, dtype=np.float64).reshape(-1, 3)
        if pts.shape[0] != fit.n_samples:
            raise ShapeError(f"sample points: got {pts.shape[0]}; need {fit.n_samples}")
        self.fit = fit
        nu, nv, nw = fit.shape
        node = np.arange(fit.n_samples).reshape(fit.shape)
        if fit.topology == "cylinder":
            node[0] = node[0, :1]  # axis samples of one w coincide: one node
        uniq, self._node_of_sample = np.unique(node.ravel(), return_inverse=True)
        self.n_nodes = uniq.size
        self._sample_of_node = uniq
        offsets = [d for d in itertools.product((-1, 0, 1), repeat=3) if d > (0, 0, 0)]
        if not diagonals:
            offsets = [d for d in offsets if sum(map(abs, d)) == 1]
        pairs = []
        periodic_v = fit.bases[1].periodic
        ii, jj, kk = np.meshgrid(np.arange(nu), np.arange(nv), np.arange(nw), indexing="ij")
        for d in offsets:
            i2, j2, k2 = ii + d[0], jj + d[1], kk + d[2]
            ok = (i2 >= 0) & (i2 < nu) & (k2 >= 0) & (k2 < nw)
            if periodic_v:
                j2 = j2 % nv
            else:
                ok &= (j2 >= 0) & (j2 < nv)
            a = self._node_of_sample[node[ii[ok], jj[ok], kk[ok]]]
            b = self._node_of_sample[node[i2[ok], j2[ok], k2[ok]]]
            pairs.append(np.stack([a, b], -1))
        e = np.concatenate(pairs)
        e = e[e[:, 0] != e[:, 1]]
        e = np.unique(np.sort(e, axis=1), axis=0)
        self.x = pts[self._sample_of_node].copy()
        length = np.linalg.norm(self.x[e[:, 1]] - self.x[e[:, 0]], axis=1)
        keep = length > 1e-12 * (np.ptp(pts, axis=0).max() or 1.0)
        self.units = np.ascontiguousarray(e[keep])
        self.rest_lengths = length[keep]
        self.stiffness = np.broadcast_to(np.asarray(stiffness, dtype=np.float64), (len(self.units),)).copy()
        self.damping = np.broadcast_to(np.asarray(damping, dtype=np.float64), (len(self.units),)).copy()
        self.mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (self.n_nodes,)).copy()
        if np.any(self.stiffness < 0) or np.any(self.damping < 0) or np.any(self.mass <= 0):
            raise ParameterError("stiffness and damping must be >= 0 and masses > 0")
        self.iterations = operator.index(iterations)
        if self.iterations < 1:
            raise ParameterError(f"iterations: got {iterations}; need >= 1")
        self.v = np.zeros_like(self.x)
        self.fixed = np.zeros(self.n_nodes, dtype=bool)
        self.external = np.zeros_like(self.x)
        self.time = 0.0
        self.factorisations = 0
        self._system_cache: _System | None = None
        self._moved_from: dict[int, FloatArray] = {}
        self._volume_rule = VolumeRule(fit.bases)

    # ------------------------------------------------------------------ set-up
    def node_of_sample(self, sample_index) -> np.ndarray:
        """Network node of sample indices (C order of the lattice)."""
        return self._node_of_sample[np.asarray(sample_index)]

    def _nodes(self, sample_mask: ArrayLike) -> np.ndarray:
        m = np.asarray(sample_mask, dtype=bool).reshape(-1)
        if m.size != self.fit.n_samples:
            raise ShapeError(f"sample mask: got {m.size} entries; need {self.fit.n_samples}")
        return m

    def fix(self, sample_mask: ArrayLike, positions: ArrayLike | None = None) -> None:
        """Fix samples (attachments), optionally moving them to given positions (one row per masked sample).

        Call it again with new positions to drive attachments (a pulled insertion): the next step
        moves them there, and the kept factorisation is reused while the fixed set stays the same.
        """
        m = self._nodes(sample_mask)
        nodes = np.unique(self._node_of_sample[m])
        if positions is not None:
            p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
            if p.shape[0] != int(m.sum()):
                raise ShapeError(f"positions: got {p.shape[0]} rows for {int(m.sum())} samples")
            if not np.all(np.isfinite(p)):
                raise ShapeError("positions: need finite coordinates (mm)", code="SAMPLE_NOT_FINITE")
            target = self._node_of_sample[np.flatnonzero(m)]
            for n in np.unique(target):
                self._moved_from.setdefault(int(n), self.x[n].copy())
            self.x[target] = p
        self.fixed[nodes] = True
        self.v[nodes] = 0.0

    def release(self, sample_mask: ArrayLike) -> None:
        """Free fixed samples again."""
        self.fixed[np.unique(self._node_of_sample[self._nodes(sample_mask)])] = False

    # ------------------------------------------------------------------ physics
    def forces(self, x: FloatArray, v: FloatArray) -> FloatArray:
        """Spring, damper and external forces on every node, (n_nodes, 3)."""
        a, b = self.units[:, 0], self.units[:, 1]
        d = x[b] - x[a]
        ln = np.linalg.norm(d, axis=1)
        n = d / ln[:, None]
        rel = np.einsum("ij,ij->i", v[b] - v[a], n)
        f = (self.stiffness * (ln - self.rest_lengths) + self.damping * rel)[:, None] * n
        out = self.external.copy()
        np.add.at(out, a, f)
        np.add.at(out, b, -f)
        return out

    def energy(self) -> float:
        """Kinetic plus elastic energy."""
        a, b = self.units[:, 0], self.units[:, 1]
        ln = np.linalg.norm(self.x[b] - self.x[a], axis=1)
        elastic = 0.5 * np.sum(self.stiffness * (ln - self.rest_lengths) ** 2)
        kinetic = 0.5 * np.sum(self.mass[:, None] * self.v ** 2)
        return float(elastic + kinetic)

    def _system(self, dt: float) -> _System:
        key = (dt, self.fixed.tobytes(), self.stiffness.tobytes(), self.damping.tobytes(), self.mass.tobytes())
        hit = self._system_cache
        if hit is not None and hit.key == key:
            return hit
        n, a, b = self.n_nodes, self.units[:, 0], self.units[:, 1]
        w = self.stiffness + self.damping / dt
        diag = self.mass / dt ** 2 + np.bincount(a, w, n) + np.bincount(b, w, n)
        lap = scipy.sparse.csr_array((np.concatenate([-w, -w, diag]),
                                      (np.concatenate([a, b, np.arange(n)]), np.concatenate([b, a, np.arange(n)]))),
                                     shape=(n, n))
        free, fixed = np.flatnonzero(~self.fixed), np.flatnonzero(self.fixed)
        if not free.size:
            raise ParameterError("every sample is fixed: free some to step the network")
        sub = lap[free][:, free].tocsr()
        best: tuple | None = None
        rcm = scipy.sparse.csgraph.reverse_cuthill_mckee(sub, symmetric_mode=True)
        for perm in (*self._lattice_orders(free), rcm):
            band = sub[perm][:, perm].tocoo()
            upper = band.row <= band.col
            kd = int(np.max(band.col[upper] - band.row[upper], initial=0))
            if best is None or kd < best[0]:
                best = (kd, perm, band, upper)
        assert best is not None
        kd, perm, band, upper = best
        ab = np.zeros((kd + 1, free.size))
        ab[kd + band.row[upper] - band.col[upper], band.col[upper]] = band.data[upper]
        factor = np.ascontiguousarray(scipy.linalg.cholesky_banded(ab, check_finite=False).T)   # row j: column j of U
        self.factorisations += 1
        self._system_cache = _System(key, free, fixed, perm, factor, lap[free][:, fixed].tocsr(),
                                     (self.mass / dt ** 2)[:, None])
        return self._system_cache

    def _lattice_orders(self, free: np.ndarray):
        """Candidate narrow-band orders of the free nodes from the lattice, one per order of the directions; a
        periodic direction is folded (0, n-1, 1, n-2, ...) so that its seam neighbours stay close."""
        ijk = np.stack(np.unravel_index(self._sample_of_node[free], self.fit.shape), -1)
        keys = []
        for a in range(3):
            n, c = self.fit.shape[a], ijk[:, a]
            if self.fit.bases[a].periodic:
                c = np.where(c < (n + 1) // 2, 2 * c, 2 * (n - 1 - c) + 1)
            keys.append(c)
        for order in itertools.permutations(range(3)):
            yield np.lexsort([keys[a] for a in order])                 # the last direction slowest

    def step(self, dt: float, *, iterations: int | None = None) -> None:
        """One backward-Euler step by projective dynamics: ``iterations`` local/global passes (default
        :attr:`iterations`), each a vectorised projection of every unit and two banded triangular solves."""
        dt = float(dt)
        if not dt > 0 or not np.isfinite(dt):
            raise ParameterError(f"dt: got {dt}; need a finite dt > 0")
        its = self.iterations if iterations is None else operator.index(iterations)
        if its < 1:
            raise ParameterError(f"iterations: got {iterations}; need >= 1")
        sys_ = self._system(dt)
        x0 = self.x.copy()
        for n, old in self._moved_from.items():
            x0[n] = old                      # where a driven attachment was when the step began
        self._moved_from = {}
        y = x0 + dt * self.v
        x = self.x.copy()
        x[sys_.free] = y[sys_.free]
        inertia = sys_.inertia[sys_.free] * y[sys_.free] + self.external[sys_.free]
        if sys_.fixed.size:
            inertia = inertia - sys_.coupling @ x[sys_.fixed]
        q = np.empty_like(x)
        a, b = self.units[:, 0], self.units[:, 1]
        c_dt = self.damping / dt
        order = sys_.free[sys_.perm]
        inertia = np.ascontiguousarray(inertia[sys_.perm].T)          # component-major, band order
        for _ in range(its):
            unit_projections(x, x0, a, b, self.rest_lengths, self.stiffness, c_dt, q)
            rhs = inertia + q[order].T           # C-contiguous (the layout of inertia)
            banded_cholesky_solve(sys_.factor, rhs)
            x[order] = rhs.T
        self.v = (x - x0) / dt
        self.x = x
        self.time += dt

    def step_explicit(self, dt: float) -> None:
        """One symplectic (semi-implicit) Euler step, for comparison: stable only for small dt."""
        f = self.forces(self.x, self.v)
        self.v = self.v + dt * f / self.mass[:, None]
        self.v[self.fixed] = 0.0
        self.x = self.x + dt * self.v
        self.time += dt

    # ----------------------------------------------------------------- volume
    def project_volume(self, target: float) -> VolumeProjection:
        """Move the free nodes, as little as possible (mass-weighted), so the refitted solid has volume ``target``.

        The volume of the solid through the samples is a cubic in the node positions. The change is along
        ``M^-1 grad`` (the minimum-norm direction of the constraint linearised where the step ended, zero at
        fixed nodes) and solved exactly along it: two more evaluations of the exact volume give the cubic's
        remaining coefficients. Fixed samples never move (bit for bit).
        """
        t = float(target)
        rule, fit = self._volume_rule, self.fit
        c0 = fit.refit(self.sample_points())
        v0, g = rule.volume_and_gradient(c0)
        t *= 1.0 if v0 >= 0 else -1.0
        if not np.isfinite(t) or t == 0:
            raise ParameterError(f"target: got {target}; need a finite, non-zero volume")
        gs = fit.refit_adjoint(g).reshape(-1, 3)
        gn = np.stack([np.bincount(self._node_of_sample, gs[:, c], self.n_nodes) for c in range(3)], -1)
        gn[self.fixed] = 0.0
        d = gn / self.mass[:, None]
        slope = float(np.vdot(gn, d))
        if slope == 0:
            raise MyosolidError("the volume does not depend on the free samples; free some boundary samples",
                                code="VOLUME_NOT_ADJUSTABLE")
        if abs(v0 - t) <= 1e-15 * abs(t):    # already there, to rounding
            return VolumeProjection(0, abs(t), abs(v0), abs(v0 - t) / abs(t), 0.0)
        d *= (t - v0) / slope                 # the linearised step: the root sought is near 1 along it
        dc = fit.refit(d[self._node_of_sample])
        c3 = rule.volume(dc)                  # V(c0 + s dc) = v0 + c1 s + c2 s^2 + c3 s^3
        c1 = t - v0
        c2 = rule.volume(c0 + dc) - v0 - c1 - c3
        s_, its = 1.0, 0
        while its < 30:                       # Newton on the cubic from s = 1 (the linear root)
            its += 1
            f = v0 - t + s_ * (c1 + s_ * (c2 + s_ * c3))
            slope_s = c1 + s_ * (2.0 * c2 + 3.0 * s_ * c3)
            if slope_s == 0:
                break
            ds = f / slope_s
            s_ -= ds
            if abs(ds) <= 1e-16 * max(1.0, abs(s_)):
                break
        v = v0 + s_ * (c1 + s_ * (c2 + s_ * c3))
        free = ~self.fixed
        self.x[free] += s_ * d[free]
        rms = float(np.sqrt(np.mean((s_ * d[free]) ** 2))) if free.any() else 0.0
        return VolumeProjection(its, abs(t), abs(v), abs(v - t) / abs(t), rms)

    # ----------------------------------------------------------------- output
    def sample_points(self) -> FloatArray:
        """Current positions of all samples (C order), (N, 3)."""
        return self.x[self._node_of_sample]

    def solid(self) -> BSplineSolid:
        """The solid refitted through the current samples (kept factorisation)."""
        return self.fit.solid(self.sample_points())

    def run(self, dt: float, steps: int, *, keep_volume: float | None = None, callback=None,
            progress=False) -> BSplineSolid:
        """Step ``steps`` times; with ``keep_volume``, project the volume after each step (:meth:`project_volume`:
        fixed samples stay where they are). ``callback(n, network, solid)`` runs after each step; ``progress``
        (True, or a callable taking a message) reports steps done."""
        steps = operator.index(steps)
        if steps < 1:
            raise ParameterError(f"steps: got {steps}; need at least 1")
        tick = progress_printer(progress, steps, "network step")
        solid = None
        for n in range(steps):
            self.step(dt)
            if keep_volume is not None:
                self.project_volume(keep_volume)
            solid = self.solid()
            if callback is not None:
                callback(n, self, solid)
            tick(n)
        assert solid is not None
        return solid
