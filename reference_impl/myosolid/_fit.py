"""Fitting a solid through samples: one sample per control point, at the maxima of the basis functions.

The samples form a tensor grid (the maxima of each direction's basis functions),
so the interpolation matrix is a Kronecker product of three 1-D collocation
matrices. Following the original method, the control points are solved as a
sequence of smaller systems, each right-hand side minus what earlier sets
contribute:

1. cap rings: the rim rows (u = 1) of the two end caps (w = 0, 1), both caps at once;
2. outer shell (u = 1, interior w) and the axis (u = 0: one point per w, a 1-D system);
3. inner caps (interior u, w = 0 and 1), both at once;
4. the interior.

For a box or a tube the same order runs over every boundary face of the
lattice. Each set's system is a Kronecker product of 1-D blocks, LU-factorised
once when the :class:`Fit` is built and reused by :meth:`Fit.refit`, which is
all that direct manipulation and simulation need when samples move.
"""

from __future__ import annotations

import itertools
import operator

import numpy as np
import scipy.linalg

from ._basis import BSplineBasis, uniform_knots
from ._errors import MyosolidError, ParameterError, ShapeError
from ._solid import BSplineSolid, as_triple, axis_spread, grid_contract
from ._tolerances import DEFAULT_TOLERANCES
from ._typing import ArrayLike, FloatArray

__all__ = ["Fit", "fit_solid", "default_bases"]

UNTANGLE_MARGIN = 0.1   # a plane section whose Jacobian falls below this share of its median is untangled
UNTANGLE_SLAB = 1 << 18  # section Jacobian values computed at once (sections are taken in slabs of about this)
UNTANGLE_GRID = ((4, 4), (6, 12))   # checking points a (u, v) span of a section: coarse, then fine
UNTANGLE_STOP = 0.75     # a solve stops once every point it sums has this share of the margin


def default_bases(shape, degree, topology: str) -> tuple[BSplineBasis, BSplineBasis, BSplineBasis]:
    """Uniform bases of a muscle lattice: clamped u and w, v periodic for cylinders and tubes."""
    shape, degree = as_triple(shape, "shape"), as_triple(degree, "degree")
    per = (False, topology in ("cylinder", "tube"), False)
    bu, bv, bw = (BSplineBasis(p, uniform_knots(n, p, periodic=q), q, axis=a)
                  for n, p, q, a in zip(shape, degree, per, "uvw", strict=True))
    return bu, bv, bw


class Fit:
    """The factorised interpolation problem of one lattice: build once, refit as often as samples move.

    Parameters
    ----------
    bases : sequence of 3 BSplineBasis
    topology : {"box", "cylinder", "tube"}

    Attributes
    ----------
    sample_grid : tuple of 3 ndarray
        Maxima of the basis functions per direction.
    sample_parameters : ndarray, shape (n_u * n_v * n_w, 3)
        The samples' parameters in C order of the lattice.
    steps : list of str
        The sets solved, in order.
    """

    def __init__(self, bases, topology: str, *, tolerances=DEFAULT_TOLERANCES) -> None:
        if topology not in ("box", "cylinder", "tube"):
            raise ParameterError(f"topology: got {topology!r}; need box, cylinder or tube")
        self.bases = tuple(bases)
        self.topology = topology
        self.tolerances = tolerances
        self.shape = tuple(b.n for b in self.bases)
        self.sample_grid = tuple(b.maxima() for b in self.bases)
        self.collocation = [b.dense(x) for b, x in zip(self.bases, self.sample_grid, strict=True)]
        g = np.meshgrid(*self.sample_grid, indexing="ij")
        self.sample_parameters = np.stack(g, -1).reshape(-1, 3)
        # Boundary and interior index sets per direction. A clamped open direction's end
        # samples see only its end control points, which decouples them.
        sets = []
        for a, (b, n) in enumerate(zip(self.bases, self.shape, strict=True)):
            if a == 0 and topology == "cylinder":
                # u = 0 is the axis, solved on its own as one point per w: the sets hold the other rows
                ends = [n - 1] if b.clamped else []
                sets.append({"b": np.array(ends, dtype=int), "i": np.arange(1, n - len(ends))})
            elif b.clamped and n >= 3:
                sets.append({"b": np.array([0, n - 1]), "i": np.arange(1, n - 1)})
            else:
                sets.append({"b": np.array([], dtype=int), "i": np.arange(n)})
        blocks = [k for k in itertools.product("bi", repeat=3)
                  if all(sets[a][k[a]].size for a in range(3))]
        blocks.sort(key=lambda k: (k.count("i"), [{"b": 0, "i": 1}[c] for c in k]))
        self._blocks = []
        self.steps = []
        # LU factors by (direction, block: 'b'oundary or 'i'nterior), and ('axis', 'w') for a cylinder's axis
        self._lu: dict[tuple[int | str, str], tuple[np.ndarray, np.ndarray]] = {}
        for k in blocks:
            idx = tuple(sets[a][k[a]] for a in range(3))
            for a in range(3):
                key = (a, k[a])
                if key not in self._lu:
                    m = self.collocation[a][np.ix_(idx[a], idx[a])]
                    self._lu[key] = scipy.linalg.lu_factor(m, check_finite=False)
            self._blocks.append((k, idx))
        # The whole problem is the Kronecker product of the three 1-D collocation matrices: keep their
        # LU factors, and their inverses formed once from those factors, for the direct re-fit.
        self._lu_full = [scipy.linalg.lu_factor(m, check_finite=False) for m in self.collocation]
        self._inverse = [scipy.linalg.lu_solve(lu, np.eye(m.shape[0]), check_finite=False)
                         for lu, m in zip(self._lu_full, self.collocation, strict=True)]
        for m in self._inverse:
            m.flags.writeable = False
        self._axis = topology == "cylinder"
        if self._axis:
            self._lu[("axis", "w")] = scipy.linalg.lu_factor(self.collocation[2], check_finite=False)
        for k, _ in self._blocks:
            self.steps.append(self._describe(k))
        if self._axis:
            self.steps.insert(next(i for i, (k, _) in enumerate(self._blocks) if k.count("i") >= 2), "axis")

    def _describe(self, k) -> str:
        if self.topology == "cylinder":
            names = {("b", "i", "b"): "cap rings", ("b", "i", "i"): "outer shell", ("i", "i", "b"): "inner caps",
                     ("i", "i", "i"): "interior"}
            return names.get(k, "".join(k))
        return {0: "corners", 1: "edges", 2: "faces", 3: "interior"}[k.count("i")] + " " + "".join(k)

    @property
    def inverses(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The inverses of the three 1-D collocation matrices (read-only): the refit of a box or a tube is
        their Kronecker product; a later stage that carries samples through fixed linear maps folds them in."""
        return tuple(self._inverse)

    @property
    def n_samples(self) -> int:
        return int(np.prod(self.shape))

    def _solve_axis(self, x: FloatArray, lu, axis: int) -> FloatArray:
        moved = np.moveaxis(x, axis, 0)
        sol = scipy.linalg.lu_solve(lu, moved.reshape(moved.shape[0], -1), check_finite=False)
        return np.moveaxis(sol.reshape(moved.shape), 0, axis)

    def _samples(self, sample_points: ArrayLike) -> FloatArray:
        s = np.asarray(sample_points, dtype=np.float64)
        if s.shape == (self.n_samples, 3):
            s = s.reshape(*self.shape, 3)
        if s.shape != (*self.shape, 3):
            raise ShapeError(f"sample points: got shape {s.shape}; need ({self.n_samples}, 3) or {(*self.shape, 3)}")
        if not np.all(np.isfinite(s)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(s))[0][:3])
            raise ShapeError(f"sample points: sample {bad} is not finite; need finite coordinates (mm)",
                             code="SAMPLE_NOT_FINITE")
        return s

    def _axis_mean(self, s: FloatArray) -> FloatArray:
        """The samples with each w index's axis copies replaced by their mean; refuses copies that split."""
        if not np.any(s[0] != s[0, :1]):
            return s                  # the copies are one point already (a network's node, a CVSF's axis)
        spread, scale = axis_spread(s)
        worst = int(np.argmax(spread))
        if spread[worst] > self.tolerances.collapse * scale:
            raise ShapeError(f"sample points: the {self.shape[1]} axis samples (u = 0) of w index {worst} differ by "
                             f"up to {spread[worst]:.3g} mm; they are one point: move them together "
                             "(Fit.move_samples moves every copy)", code="REFIT_AXIS_SPLIT")
        s = s.copy()
        s[0] = s[0].mean(axis=0, keepdims=True)
        return s

    def refit(self, sample_points: ArrayLike, *, method: str = "kronecker") -> FloatArray:
        """Control points that interpolate the samples, with the kept factorisation.

        Parameters
        ----------
        sample_points : array_like, shape (n_u * n_v * n_w, 3) or (n_u, n_v, n_w, 3)
            Points at :attr:`sample_parameters` (C order).
        method : {"kronecker", "partitioned"}
            ``"partitioned"`` solves the method's sequence of sets (cap rings,
            outer shell and axis, inner caps, interior), each right-hand side
            minus what earlier sets contribute. ``"kronecker"`` (default, the
            fastest) applies the kept 1-D factors direction by direction, which
            is the same linear map: both give the same control points to
            rounding (the test suite checks it).

        On a cylinder the ``n_v`` axis samples (u = 0) of one w index are one
        point: the axis row is the 1-D refit of their mean (spec ``#refit``), and
        samples whose copies differ by more than the collapse tolerance are
        refused (``REFIT_AXIS_SPLIT``), never silently averaged: move every copy
        (:meth:`move_samples`).

        Returns
        -------
        control_points : ndarray, shape (n_u, n_v, n_w, 3)
        """
        s = self._samples(sample_points)
        if self._axis:
            s = self._axis_mean(s)
        if method == "kronecker":
            iu, iv, iw = self._inverse
            nu, nv, nw = self.shape
            x = (iu @ s.reshape(nu, -1)).reshape(nu * nv, nw, 3)
            x = np.matmul(iw, x).reshape(nu, nv, nw * 3)      # w, batched over (u, v) rows
            cp = np.matmul(iv, x).reshape(nu, nv, nw, 3)      # v, batched over u layers
            if self._axis:
                cp[0] = (iw @ s[0, 0])[None]                   # the axis: one point per w, exactly
            return cp
        if method != "partitioned":
            raise ParameterError(f"method: got {method!r}; need 'kronecker' or 'partitioned'")
        cp = np.zeros_like(s)
        steps = list(self._blocks)
        axis_done = not self._axis
        for k, idx in steps:
            if not axis_done and k.count("i") >= 2:
                # the axis: one point per w, from the (averaged) samples at u = 0
                a = scipy.linalg.lu_solve(self._lu[("axis", "w")], s[0, 0], check_finite=False)
                cp[0] = a[None, :, :]
                axis_done = True
            tu, tv, tw = (self.collocation[a][idx[a]] for a in range(3))
            rhs = s[np.ix_(*idx)] - grid_contract(tu, tv, tw, cp)
            x = rhs
            for a in range(3):
                x = self._solve_axis(x, self._lu[(a, k[a])], a)
            cp[np.ix_(*idx)] = x
        return cp

    def refit_adjoint(self, control_gradient: ArrayLike) -> FloatArray:
        """The transpose of :meth:`refit`: a gradient with respect to the control points, pulled back to the samples.

        For any function ``f`` of the control points, ``d f(refit(s)) / d s = refit_adjoint(df/dC)``
        (shape (n_u, n_v, n_w, 3)); on a cylinder the axis copies of one w index share their gradient.
        """
        g = np.asarray(control_gradient, dtype=np.float64)
        if g.shape != (*self.shape, 3):
            raise ShapeError(f"control gradient: got shape {g.shape}; need {(*self.shape, 3)}")
        iu, iv, iw = self._inverse
        nu, nv, nw = self.shape
        if self._axis:
            axis = g[0].sum(axis=0)                            # the axis row repeats one point per w
            g = g.copy()
            g[0] = 0.0
        x = np.matmul(iv.T, g.reshape(nu, nv, nw * 3)).reshape(nu * nv, nw, 3)
        x = np.matmul(iw.T, x).reshape(nu, -1)
        out = (iu.T @ x).reshape(nu, nv, nw, 3)
        if self._axis:
            out[0] = out[0].mean(axis=0, keepdims=True) + (iw.T @ axis)[None] / nv
        return out

    def coincident(self, index) -> np.ndarray:
        """Flat indices of the samples that are one point with sample ``index`` (C order): itself, or, on a
        cylinder's axis, the ``n_v`` copies of its w index."""
        i = operator.index(index)
        if not 0 <= i < self.n_samples:
            raise ParameterError(f"sample index: got {i}; need 0 <= index < {self.n_samples}")
        iu, _, iw = np.unravel_index(i, self.shape)
        if self._axis and iu == 0:
            return np.ravel_multi_index((np.zeros(self.shape[1], int), np.arange(self.shape[1]),
                                         np.full(self.shape[1], iw)), self.shape)
        return np.array([i])

    def move_samples(self, sample_points: ArrayLike, indices, positions: ArrayLike) -> FloatArray:
        """A copy of the samples with samples ``indices`` at ``positions``, every coincident copy moved with them.

        Direct manipulation: move one sample (or several), then :meth:`solid` refits. On a cylinder,
        moving one axis sample moves all ``n_v`` copies of its w index (they are one point).
        """
        s = self._samples(sample_points).reshape(-1, 3).copy()
        idx = np.atleast_1d(np.asarray(indices))
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if idx.ndim != 1 or pos.shape[0] != idx.size:
            raise ShapeError(f"positions: got {pos.shape[0]} for {idx.size} indices; need one point per index")
        for i, p in zip(idx, pos, strict=True):
            s[self.coincident(i)] = p
        return s

    def solid(self, sample_points: ArrayLike, *, method: str = "kronecker", certify: bool = False) -> BSplineSolid:
        """The solid through the samples (see :meth:`refit`).

        With ``certify``, the Jacobian certificate is run on the result and a solid that folds (or turns
        left-handed) is refused with ``REFIT_FOLDED``, naming where; without it nothing checks (an
        animation checks per frame with :class:`~myosolid.FoldMonitor`, on the spans that moved).
        """
        out = BSplineSolid.from_bases(self.bases, self.refit(sample_points, method=method), self.topology)
        if certify:
            cert = out.jacobian_certificate()
            if cert.status in ("folded", "negative"):
                u, v, w = cert.where
                raise MyosolidError(f"the refitted solid folds: det J <= 0 near (u, v, w) = ({u:.3f}, {v:.3f}, "
                                    f"{w:.3f}) (certificate: {cert.status}); move the samples less far or "
                                    "in smaller steps", code="REFIT_FOLDED")
        return out

    def untangle_sections(self, sample_points: ArrayLike, normal: ArrayLike, *, margin: float = UNTANGLE_MARGIN,
                          max_iter: int = 30, between: int = 7, rounds: int = 2) -> tuple[FloatArray, list[dict]]:
        """Samples moved inside plane sections, so that the solid's sections turn one way (det J > 0).

        For a cylinder whose samples at each w lie in one plane normal to ``normal`` (contour planes), the
        solid's iso-w section at any w is a 2-D spline in that plane, and det J is the section's Jacobian
        ``det [x_u, x_v]`` times ``dh/dw``. The section Jacobian is checked, divided by ``u`` (a polar map's
        vanishes linearly at the axis), at each row of samples and at ``between`` sections inside each gap
        between rows, on a grid of points a (u, v) span (``UNTANGLE_GRID``: coarse, then fine; a few more
        towards the axis). Where it falls below ``margin`` times that section's median, the interior
        control rows (0 < u < 1; the axis and the rim stay, so the lateral surface, and with it the volume
        and the distance to a source, do not change) are moved in the plane by L-BFGS, minimising the
        squared shortfall below the margin plus a small pull back to where they were, over the grid points
        within three margins of falling short (re-chosen, up to 4 times, until no other point falls short of
        half the margin), each solve stopping at the first iterate where all those points have ``UNTANGLE_STOP``
        of the margin, or after ``max_iter`` iterations: first each row's section alone; then, for every section
        still short of half the margin, the rows it reaches (a row's section: that row and its two neighbours; a
        section between rows k and k + 1: rows k - 1 to k + 2, since the w basis blends them), each run of such
        rows together against every section they reach, ``rounds`` times on the coarse grid, then on the
        fine one. A stack whose sections do not all turn the same way as a whole is left alone. The
        samples are then the moved interpolant's values at the sample parameters, which :meth:`solid`
        fits exactly. Nothing here proves det J > 0: the solid's certificate does.

        Parameters
        ----------
        sample_points : array_like, shape (n_u * n_v * n_w, 3)
        normal : array_like, shape (3,)
            The planes' common normal.
        margin : float
            The share of a section's median Jacobian below which it is untangled.
        max_iter : int
            L-BFGS iterations per solve.
        between : int
            Sections checked inside each gap between rows of samples.
        rounds : int
            Passes over all sections on each grid.

        Returns
        -------
        samples : ndarray, shape (n_u * n_v * n_w, 3)
            The samples, those of untouched rows bit for bit (all of them when the rows are not plane sections).
        moved : list of dict
            One entry per row moved: ``index`` (of w), ``before`` and ``after`` (the smallest scaled section
            Jacobian at the row on the fine grid, as a share of its median), ``moved_mm`` (the largest sample
            move).
        """
        import scipy.optimize
        import scipy.sparse

        if self.topology != "cylinder":
            raise ParameterError(f"untangle_sections: got topology {self.topology!r}; need a cylinder")
        n = np.asarray(normal, dtype=np.float64)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
            raise ParameterError(f"normal: got {n!r}; need a finite non-zero 3-vector")
        n = n / np.linalg.norm(n)
        for name, value, lowest in (("between", between, 0), ("rounds", rounds, 0), ("max_iter", max_iter, 1)):
            if operator.index(value) < lowest:
                raise ParameterError(f"{name}: got {value}; need at least {lowest}")
        if not (np.isfinite(margin) and margin > 0):
            raise ParameterError(f"margin: got {margin}; need a positive share")
        s = np.array(self._samples(sample_points))
        n_u, n_v, n_w = self.shape
        ex = np.eye(3)[int(np.argmin(np.abs(n)))]
        ex = ex - (ex @ n) * n
        ex /= np.linalg.norm(ex)
        ey = np.cross(n, ex)
        height = s @ n
        extent = np.ptp(s @ ex, axis=(0, 1)) + np.ptp(s @ ey, axis=(0, 1))
        if n_u < 3 or np.any(extent == 0) or np.any(np.ptp(height, axis=(0, 1)) > self.tolerances.planar * extent):
            return s.reshape(-1, 3), []                         # not plane sections
        bu, bv = self.bases[0], self.bases[1]

        def grid(per):
            """Basis tables of a (u, v) grid ``per`` points a span (``per`` = (u, v)): u values and derivatives,
            v values and derivatives (sparse, and as the few functions each point sees), and 1 / u."""
            ue = np.linspace(0.0, 1.0, per[0] * (n_u - 1) + 1)[1:]
            ue = np.r_[ue[0] * np.array([0.125, 0.25, 0.5]), ue]       # and towards the axis, where det J / u is set
            ve = np.arange(per[1] * n_v) / (per[1] * n_v)
            vals, vidx = bv.evaluate(ve, 1)
            return {"b0": bu.dense(ue), "b1": bu.dense(ue, 1), "c0": bv.design_matrix(ve).tocsr(),
                    "c1": bv.design_matrix(ve, 1).tocsr(), "vals": vals, "vidx": vidx, "by_u": 1.0 / ue}

        coarse, fine = grid(UNTANGLE_GRID[0]), grid(UNTANGLE_GRID[1])

        def along_v(m, t):                                      # m (P, n) applied along t's axis 2 (E, U, n, ...)
            e, uu, nn = t.shape[:3]
            r = m @ np.moveaxis(t, 2, 0).reshape(nn, -1)
            return np.moveaxis(r.reshape(m.shape[0], e, uu, *t.shape[3:]), 0, 2)

        def jac(nets, g):                                       # nets (E, n_u, n_v, 2) -> (E, u points, v points)
            du = along_v(g["c0"], np.einsum("ui,eivd->euvd", g["b1"], nets))
            dv = along_v(g["c1"], np.einsum("ui,eivd->euvd", g["b0"], nets))
            return (du[..., 0] * dv[..., 1] - dv[..., 0] * du[..., 1]) * g["by_u"][:, None]

        p2 = np.stack([s @ ex, s @ ey], -1)                     # (n_u, n_v, n_w, 2)
        q0 = np.einsum("ia,ajkd,jb->ibkd", self._inverse[0], p2, self._inverse[1].T)
        q = q0.copy()
        wk = self.sample_grid[2]
        t = np.arange(1, between + 1) / (between + 1)
        w_gap = (wk[:-1, None] + t[None] * np.diff(wk)[:, None]).ravel()
        gap_of = np.repeat(np.arange(n_w - 1), between)
        beta_gap = self.bases[2].dense(w_gap) @ self._inverse[2]     # gap sections from the rows' nets
        eye = np.eye(n_w)
        free = slice(1, n_u - 1)

        def nets(beta, qq):     # the sections' nets (E, n_u, n_v, 2) from the rows' (n_u, n_v, K, 2)
            return (beta @ np.moveaxis(qq, 2, 0).reshape(qq.shape[2], -1)).reshape(len(beta), n_u, n_v, 2)

        def slabs(beta, g, qq):
            """(sections, section Jacobians on grid g) in slabs of sections, so that memory stays bounded."""
            per = max(1, UNTANGLE_SLAB // (len(g["by_u"]) * len(g["vidx"])))
            for a in range(0, len(beta), per):
                yield slice(a, a + per), jac(nets(beta[a:a + per], qq), g)

        def reduce(beta, g, qq, how):
            out = np.empty(len(beta))
            for part, d in slabs(beta, g, qq):
                out[part] = how(d, axis=(1, 2))
            return out

        med = reduce(eye, coarse, q0, np.median)
        sgn = np.sign(np.median(med))
        scale_rows = np.abs(med)
        scale_gap = np.abs(reduce(beta_gap, coarse, q0, np.median))

        def least(beta, g, scale):                              # the smallest share of each section
            return sgn * reduce(beta, g, q, np.min if sgn > 0 else np.max) / scale
        radius2 = np.mean((q0[-1] - q0[-1].mean(axis=0, keepdims=True)) ** 2, axis=(0, 2))   # per row
        if sgn == 0 or np.any(np.sign(med) != sgn) or np.any(scale_gap == 0) or np.any(radius2 == 0):
            # a section turning the other way as a whole (or degenerate) is not a fold moving samples in its
            # plane can undo: nothing is moved
            return s.reshape(-1, 3), []
        share_rows = sgn * reduce(eye, coarse, q0, np.min if sgn > 0 else np.max) / scale_rows
        before = sgn * reduce(eye, fine, q0, np.min if sgn > 0 else np.max) / scale_rows
        pull = 1e-3 / radius2

        def solve(k_idx, beta, scale, g):
            """Move rows k_idx's interior nets; sections beta @ nets (beta (E, n_w)), each with its scale.

            The shortfall is summed over the grid points within three margins of falling short (an active
            set: the rest cannot matter until they come close), re-chosen, up to 4 times, until no other point
            falls short of half the margin.
            """
            bk = beta[:, k_idx]
            rest = nets(beta, q) - nets(bk, q[:, :, k_idx])
            n_k = len(k_idx)
            # the rows' nets as (row, u, v and coordinate): the solve's variables are their interior layers
            start = np.ascontiguousarray(np.moveaxis(q[:, :, k_idx], 2, 0)).reshape(n_k, n_u, 2 * n_v)
            ref = np.moveaxis(q0[:, :, k_idx], 2, 0).reshape(n_k, n_u, 2 * n_v)[:, free]
            w_pull = pull[k_idx][:, None, None]
            n_e, n_ue = len(beta), len(g["by_u"])
            active = np.zeros((n_e, n_ue, len(g["vidx"])), dtype=bool)
            for _ in range(4):
                missed = False
                for part, d in slabs(beta, g, q):
                    share = sgn * d / scale[part, None, None]
                    missed |= bool(np.any((share <= 0.5 * margin) & ~active[part]))
                    active[part] |= share <= 3.0 * margin
                if not missed:
                    break
                e, i, j = np.nonzero(active)
                # the (section, u) rows the points lie on: their x_u and x_v along v are affine in the moved nets
                uniq, r = np.unique(e * n_ue + i, return_inverse=True)
                e_r, i_r = uniq // n_ue, uniq % n_ue
                m1 = (bk[e_r][:, :, None] * g["b1"][i_r][:, None, :]).reshape(len(uniq), -1)   # (R, K n_u)
                m0 = (bk[e_r][:, :, None] * g["b0"][i_r][:, None, :]).reshape(len(uniq), -1)
                rest_r = rest.reshape(n_e, n_u, 2 * n_v)[e_r]
                c1 = np.einsum("ra,rab->rb", g["b1"][i_r], rest_r)
                c0 = np.einsum("ra,rab->rb", g["b0"][i_r], rest_r)
                # x_u and x_v at each point: a few v basis functions of its row's coefficients (sparse rows)
                cols = (r[:, None] * n_v + g["vidx"][j]).ravel()
                rows = np.repeat(np.arange(len(r)), g["vidx"].shape[1])
                size = (len(r), len(uniq) * n_v)
                s0 = scipy.sparse.csr_array((g["vals"][0][j].ravel(), (rows, cols)), shape=size)
                s1 = scipy.sparse.csr_array((g["vals"][1][j].ravel(), (rows, cols)), shape=size)
                s0t, s1t = s0.T.tocsr(), s1.T.tocsr()
                by_u = g["by_u"][i]
                sc = sgn / scale[e] * by_u          # the signed share of a point per unit of det [x_u, x_v]
                least_share: list = [-np.inf, None]     # of the point evaluated last, and that point

                def stop(xk, least_share=least_share):      # after each iteration, at its iterate xk
                    if least_share[0] >= UNTANGLE_STOP * margin and np.array_equal(least_share[1], xk):
                        raise StopIteration

                def objective(z, s0=s0, s1=s1, s0t=s0t, s1t=s1t, sc=sc, m1=m1, m0=m0, c1=c1, c0=c0,
                              least_share=least_share):
                    qt = start.copy()
                    qt[:, free] = z.reshape(n_k, n_u - 2, 2 * n_v)
                    flat = qt.reshape(-1, 2 * n_v)
                    du = s0 @ (c1 + m1 @ flat).reshape(-1, 2)
                    dv = s1 @ (c0 + m0 @ flat).reshape(-1, 2)
                    share = (du[:, 0] * dv[:, 1] - dv[:, 0] * du[:, 1]) * sc
                    least_share[:] = [share.min(), z.copy()]
                    short = np.maximum(margin - share, 0.0)
                    gd = -2.0 * short * sc
                    # det = x_u y_v - x_v y_u: x_u, y_u through (u', v); x_v, y_v through (u, v')
                    g1 = s0t @ np.stack([gd * dv[:, 1], -gd * dv[:, 0]], -1)
                    g0 = s1t @ np.stack([-gd * du[:, 1], gd * du[:, 0]], -1)
                    gq = (m1.T @ g1.reshape(-1, 2 * n_v) + m0.T @ g0.reshape(-1, 2 * n_v)).reshape(qt.shape)
                    off = qt[:, free] - ref
                    f = float((short ** 2).sum()) + float((w_pull * off ** 2).sum())
                    return f, (gq[:, free] + 2.0 * w_pull * off).ravel()

                x = scipy.optimize.minimize(objective, start[:, free].ravel(), jac=True, method="L-BFGS-B",
                                            callback=stop, options={"maxiter": int(max_iter)}).x
                start[:, free] = x.reshape(n_k, n_u - 2, 2 * n_v)
                q[:, :, k_idx] = np.moveaxis(start.reshape(n_k, n_u, n_v, 2), 0, 2)

        for k in np.flatnonzero(share_rows <= margin):          # each row's own section first
            solve(np.array([k]), eye[[k]], scale_rows[[k]], coarse)
        # then every section, rows and those between them: a section short of half the margin moves the rows
        # whose nets it blends most (the w basis's reach), each run of such rows together, checked against
        # every section those rows reach
        beta_all = np.vstack([eye, beta_gap])
        scale_all = np.r_[scale_rows, scale_gap]
        lo = np.r_[np.arange(n_w) - 1, gap_of - 1].clip(0, n_w - 1)          # rows each section moves
        hi = np.r_[np.arange(n_w) + 1, gap_of + 2].clip(0, n_w - 1)
        for g in (coarse, fine):                                 # coarse checks first, then fine
            for _ in range(int(rounds)):
                bad = np.flatnonzero(least(beta_all, g, scale_all) <= 0.5 * margin)
                if not bad.size:
                    break
                cover = np.zeros(n_w, dtype=bool)
                for e in bad:
                    cover[lo[e]:hi[e] + 1] = True
                edges = np.flatnonzero(np.diff(np.r_[0, cover.astype(int), 0]))
                for first, end in zip(edges[::2], edges[1::2], strict=True):      # each run of covered rows
                    k_idx = np.arange(first, end)
                    e_idx = np.flatnonzero((hi >= first) & (lo <= end - 1))   # every section the rows reach
                    solve(k_idx, beta_all[e_idx], scale_all[e_idx], g)
        after = least(eye, fine, scale_rows)
        moved = []
        for k in np.flatnonzero(np.any(q != q0, axis=(0, 1, 3))):
            p_new = np.einsum("ia,ajd,jb->ibd", self.collocation[0], q[:, :, k], self.collocation[1].T)
            delta = (p_new - p2[:, :, k])[..., :1] * ex + (p_new - p2[:, :, k])[..., 1:] * ey
            delta[0] = 0.0                                  # the axis point stays exactly
            delta[-1] = 0.0                                 # and so does the rim
            s[:, :, k] += delta
            moved.append({"index": int(k), "before": float(before[k]), "after": float(after[k]),
                          "moved_mm": float(np.linalg.norm(delta, axis=-1).max())})
        return s.reshape(-1, 3), moved

    @classmethod
    def for_solid(cls, solid: BSplineSolid) -> Fit:
        """The fit of an existing solid's lattice (its bases and topology)."""
        return cls(solid.bases, solid.topology, tolerances=solid.tolerances)


def fit_solid(cvsf, shape=(4, 24, 34), degree=(3, 3, 3), topology: str = "cylinder"):
    """Fit a solid to a CVSF: sample it at the basis maxima and interpolate.

    Parameters
    ----------
    cvsf : callable
        ``cvsf(params (N, 3)) -> points (N, 3)``; a :class:`ContourCVSF` or
        :class:`BundleCVSF` (anything with ``on_grid(u, v, w)`` is sampled on the
        tensor grid directly).
    shape, degree : sequences of 3 int
    topology : {"cylinder", "tube", "box"}

    Returns
    -------
    solid : BSplineSolid
    fit : Fit
        Keeps the factorisation: ``fit.solid(moved_samples)`` refits.
    samples : ndarray, shape (N, 3)
        The sample points (C order of the lattice), at ``fit.sample_parameters``.
    """
    fit = Fit(default_bases(shape, degree, topology), topology)
    if hasattr(cvsf, "on_grid"):
        pts = cvsf.on_grid(*fit.sample_grid).reshape(-1, 3)
    else:
        pts = np.asarray(cvsf(fit.sample_parameters), dtype=np.float64)
    return fit.solid(pts, method="partitioned"), fit, pts
