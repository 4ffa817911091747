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
