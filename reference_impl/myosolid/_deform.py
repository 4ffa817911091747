"""Deformation: volume-preserving change of control points and a viscoelastic network on the samples.

* :func:`preserve_volume` projects a deformed lattice onto the set of lattices
  with a given exact volume, as close as possible in least squares (the
  original method's volume-conserving deformation): the volume is a cubic
  polynomial in the control points with an exact gradient, so a sequential
  quadratic programme on the one constraint converges in a few iterations.
* :class:`ViscoelasticNetwork` joins the fit's samples by Kelvin-Voigt units
  (spring and damper in parallel) along lattice neighbours and diagonals, with
  masses at the samples, fixed samples for attachments and external forces; it
  steps implicitly (backward Euler, linearised once per step) and refits the
  control points from the samples after each step with the kept factorisation,
  optionally restoring the volume.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from ._errors import MyosolidError, ParameterError, ShapeError
from ._fit import Fit
from ._solid import BSplineSolid, axis_spread
from ._typing import ArrayLike, FloatArray

__all__ = ["preserve_volume", "VolumeProjection", "ViscoelasticNetwork"]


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
    current = BSplineSolid.from_bases(solid.bases, x, solid.topology)
    it = 0
    for _ in range(max_iter):
        it += 1
        v = current.signed_volume()
        g = current.volume_gradient() * free[..., None]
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
        current = BSplineSolid.from_bases(solid.bases, x, solid.topology)
        err = abs(current.signed_volume() - t) / abs(t)
        if err <= tol:
            break
    vol = current.signed_volume()
    result = BSplineSolid.from_bases(solid.bases, np.ascontiguousarray(x), solid.topology)
    if not full_output:
        return result
    info = VolumeProjection(it, abs(t), abs(vol), abs(vol - t) / abs(t), float(np.sqrt(np.mean((x - c0) ** 2))))
    return result, info


class ViscoelasticNetwork:
    """Kelvin-Voigt units between the fit's samples, integrated implicitly, refitting the solid each step.

    Parameters
    ----------
    fit : Fit
        The lattice's factorised fit (samples at the basis maxima).
    sample_points : array_like, shape (N, 3)
        Rest positions of the samples (mm); the network is at rest there.
    stiffness, damping : float or array_like
        Per unit (spring N/mm and damper N s/mm), broadcast over :attr:`units`.
    mass : float or array_like
        Per node (kg... any consistent unit system), broadcast over the nodes.
    diagonals : bool
        Add face and body diagonals of each lattice cell to the neighbours.

    Attributes
    ----------
    units : ndarray of int, shape (E, 2)
        Node pairs joined by a unit. Nodes are the distinct samples (a
        cylinder's axis samples of one w index are one node).
    rest_lengths : ndarray, shape (E,)
    x, v : ndarray, shape (n_nodes, 3)
        Positions and velocities.
    """

    def __init__(self, fit: Fit, sample_points: ArrayLike, *, stiffness=1.0, damping=0.1, mass=1.0,
                 diagonals: bool = True) -> None:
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
        self.units = e[keep]
        self.rest_lengths = length[keep]
        self.stiffness = np.broadcast_to(np.asarray(stiffness, dtype=np.float64), (len(self.units),)).copy()
        self.damping = np.broadcast_to(np.asarray(damping, dtype=np.float64), (len(self.units),)).copy()
        self.mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (self.n_nodes,)).copy()
        if np.any(self.stiffness < 0) or np.any(self.damping < 0) or np.any(self.mass <= 0):
            raise ParameterError("stiffness and damping must be >= 0 and masses > 0")
        self.v = np.zeros_like(self.x)
        self.fixed = np.zeros(self.n_nodes, dtype=bool)
        self.external = np.zeros_like(self.x)
        self.time = 0.0

    # ------------------------------------------------------------------ set-up
    def node_of_sample(self, sample_index) -> np.ndarray:
        """Network node of sample indices (C order of the lattice)."""
        return self._node_of_sample[np.asarray(sample_index)]

    def fix(self, sample_mask: ArrayLike, positions: ArrayLike | None = None) -> None:
        """Fix samples (attachments), optionally moving them to given positions first."""
        m = np.asarray(sample_mask, dtype=bool).reshape(-1)
        nodes = np.unique(self._node_of_sample[m])
        if positions is not None:
            p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
            self.x[self._node_of_sample[np.flatnonzero(m)]] = p
        self.fixed[nodes] = True
        self.v[nodes] = 0.0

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

    def _jacobians(self, x: FloatArray, v: FloatArray):
        """d f / d x and d f / d v as sparse (3n x 3n) matrices."""
        a, b = self.units[:, 0], self.units[:, 1]
        d = x[b] - x[a]
        ln = np.linalg.norm(d, axis=1)
        n = d / ln[:, None]
        nn = np.einsum("ei,ej->eij", n, n)
        eye = np.eye(3)[None]
        k, c, l0 = self.stiffness, self.damping, self.rest_lengths
        rel = np.einsum("ij,ij->i", v[b] - v[a], n)
        # spring: k [nn + (1 - l0/l)(I - nn)]; damper: its geometric part c (rel / l)(I - nn) (the direction n
        # turns as the unit moves) and its velocity part c nn
        kx = k[:, None, None] * (nn + (1.0 - l0 / ln)[:, None, None] * (eye - nn))
        kx += (c * rel / ln)[:, None, None] * (eye - nn)
        kv = c[:, None, None] * nn
        return self._assemble(kx), self._assemble(kv)

    def _assemble(self, blocks: FloatArray) -> scipy.sparse.csr_array:
        """Sum the unit blocks into the global matrix of d f / d (.): +K on (a,b),(b,a), -K on (a,a),(b,b)."""
        a, b = self.units[:, 0], self.units[:, 1]
        r = np.arange(3)
        rows, cols, vals = [], [], []
        for p, q, s in ((a, a, -1.0), (b, b, -1.0), (a, b, 1.0), (b, a, 1.0)):
            rows.append((3 * p[:, None, None] + r[None, :, None]).repeat(3, axis=2).ravel())
            cols.append((3 * q[:, None, None] + r[None, None, :]).repeat(3, axis=1).ravel())
            vals.append((s * blocks).ravel())
        n = 3 * self.n_nodes
        return scipy.sparse.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                      shape=(n, n))

    def step(self, dt: float) -> None:
        """One backward-Euler step (linearised): (M - dt Dv - dt^2 Dx) dv = dt (f + dt Dx v)."""
        dt = float(dt)
        if not dt > 0:
            raise ParameterError(f"dt: got {dt}; need > 0")
        f = self.forces(self.x, self.v)
        dfx, dfv = self._jacobians(self.x, self.v)
        m = scipy.sparse.diags(np.repeat(self.mass, 3))
        a = (m - dt * dfv - dt * dt * dfx).tocsc()
        rhs = dt * (f.ravel() + dt * (dfx @ self.v.ravel()))
        free = np.repeat(~self.fixed, 3)
        dv = np.zeros(3 * self.n_nodes)
        sub = a[free][:, free]
        dv[free] = scipy.sparse.linalg.spsolve(sub, rhs[free])
        self.v = (self.v.ravel() + dv).reshape(-1, 3)
        self.v[self.fixed] = 0.0
        self.x = self.x + dt * self.v
        self.time += dt

    def step_explicit(self, dt: float) -> None:
        """One symplectic (semi-implicit) Euler step, for comparison: stable only for small dt."""
        f = self.forces(self.x, self.v)
        self.v = self.v + dt * f / self.mass[:, None]
        self.v[self.fixed] = 0.0
        self.x = self.x + dt * self.v
        self.time += dt

    def sample_points(self) -> FloatArray:
        """Current positions of all samples (C order), (N, 3)."""
        return self.x[self._node_of_sample]

    def solid(self, *, keep_volume: float | None = None) -> BSplineSolid:
        """The solid refitted through the current samples (kept factorisation), volume restored if asked."""
        s = self.fit.solid(self.sample_points())
        if keep_volume is not None:
            s = preserve_volume(s, target=keep_volume)
        return s

    def run(self, dt: float, steps: int, *, keep_volume: float | None = None, callback=None) -> BSplineSolid:
        """Step ``steps`` times; after each step refit the solid (and restore its volume if asked).

        With ``keep_volume``, the volume-corrected solid's samples replace the
        network's positions, so the constraint holds at every step.
        """
        solid = None
        for n in range(int(steps)):
            self.step(dt)
            solid = self.fit.solid(self.sample_points())
            if keep_volume is not None:
                solid = preserve_volume(solid, target=keep_volume)
                corrected = solid.evaluate(self.fit.sample_parameters)
                self.x = corrected[self._sample_of_node]
            if callback is not None:
                callback(n, self, solid)
        if solid is None:   # no step taken
            raise ParameterError(f"steps: got {steps}; need at least 1")
        return solid
