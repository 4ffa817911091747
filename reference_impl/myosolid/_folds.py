"""Fold monitoring for animated solids: the det J certificate kept up to date span by span.

:meth:`BSplineSolid.jacobian_certificate` bounds det J on every knot span (about
130 ms for the 2160 spans of a catalogue soleus). Between two frames of an
animation most spans barely move, and a bound on how far their Bernstein
coefficients can have moved shows that their sign cannot have changed. A
:class:`FoldMonitor` certifies the whole solid once, then per frame re-certifies
exactly only the spans that motion could have brought to det J <= 0.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

import numpy as np

from ._errors import ParameterError
from ._solid import BSplineSolid
from ._typing import FloatArray

__all__ = ["FoldMonitor", "FoldReport"]

# A span is skipped only if its certified bound exceeds the motion bound by ``_ROUNDING * kappa * eps`` of the
# coefficients' size bound (A + a)(B + b)(C + c), kappa the product of the inverse Bernstein matrices' norms (how
# the conversion from samples amplifies rounding: 7e5 for degree (2, 3, 3), whose measured coefficient errors stay
# near 2e-10 of the size bound, a thousandth of the margin).
_ROUNDING = 1e3
# Most reference lattices kept; beyond, the oldest is folded into the next one (triangle inequality, a slack).
_MAX_EPOCHS = 4


@dataclass(frozen=True)
class FoldReport:
    """Result of :meth:`FoldMonitor.check` for one frame.

    Attributes
    ----------
    status : str
        ``"positive"``: det J > 0 proven on the whole open solid (det J / u > 0 on
        a collapsed axis), as :class:`JacobianCertificate`; ``"folded"``: a sample
        with det J <= 0 was found (a left-handed solid, which the full certificate
        calls ``"negative"``, is folded here); ``"undecided"``: neither.
    lower_bound : float
        A lower bound of det J over the solid divided by |mean of det J| (the
        absolute volume), as :attr:`JacobianCertificate.lower_bound`: the new
        Bernstein bounds of the spans checked, the old bound less the motion bound
        of the others (so it may lie below the full certificate's).
    where : tuple of float or None
        Parameters (u, v, w) of the smallest det J sample among the spans checked
        this frame (for a fold, the full certificate's ``where``); None when no
        span was checked.
    spans_checked : int
        Knot spans re-certified this frame.
    spans_total : int
        Knot spans of the solid.
    folded_spans : tuple of (int, int, int)
        Span indices (iu, iv, iw) with a sample det J <= 0, in C order.
    """

    status: str
    lower_bound: float
    where: tuple[float, float, float] | None
    spans_checked: int
    spans_total: int
    folded_spans: tuple[tuple[int, int, int], ...]

    @property
    def positive(self) -> bool:
        return self.status == "positive"


class FoldMonitor:
    """Per-frame fold detection for a solid that moves: the certificate re-run only where motion can matter.

    Parameters
    ----------
    solid : BSplineSolid
        The first frame; it is certified in full (:meth:`BSplineSolid.det_bernstein`
        on every span), and its per-span bounds and lattice are kept.
    max_refinements : int, default 4
        Subdivision levels of each certification, as in
        :meth:`BSplineSolid.jacobian_certificate`.

    Attributes
    ----------
    report : FoldReport
        The report of the last frame (the first one after construction).
    checked_spans : ndarray of int, shape (report.spans_checked, 3)
        The spans (iu, iv, iw) the last frame re-certified.
    spans_total : int

    Notes
    -----
    **The skip rule.** Write ``X_a = dV/da`` on a knot span. Its B-spline control
    points are ``Q^a_i = p_a (C_{i+1} - C_i) / (t_{i+p_a+1} - t_{i+1})`` along ``a``
    (normalised, unrolled knots), and on the span its Bezier coefficients are
    convex combinations of the ``Q^a`` in the span's window (knot insertion to full
    multiplicity averages). ``det J = X_u . (X_v x X_w)`` is trilinear, and the
    product of Bernstein polynomials of degrees m and n has the coefficients
    ``sum_{i+j=k} C(m,i) C(n,j) / C(m+n,k) a_i b_j``, weights >= 0 that sum to 1
    (Vandermonde): so each Bernstein coefficient of det J (degree 3p - 1 per
    direction) is a convex combination ``sum w T(a, b, c)`` of triple products
    ``T = a . (b x c)`` of Bezier coefficients of ``X_u, X_v, X_w``, with weights
    fixed by the bases. Let ``A = max |Q^u|`` over the window when the span was
    certified and ``alpha = max |Q^u_now - Q^u_then|`` (the change's Bezier
    coefficients are the same averages of the change of ``Q``), likewise ``B,
    beta`` for v and ``C, gamma`` for w. Expanding the trilinear difference into its
    seven terms, each bounded by the product of the norms,
    ``|T(a+da, b+db, c+dc) - T(a, b, c)| <= (A+alpha)(B+beta)(C+gamma) - ABC = D``;
    a convex combination moves no more, and de Casteljau subdivision forms convex
    combinations again, so every coefficient of every sub-block the certificate
    used moved by at most ``D``. A span certified with bound ``L > D`` therefore
    still has every coefficient >= L - D > 0: det J > 0 on it. The monitor skips a
    span when ``L - D > m (A+alpha)(B+beta)(C+gamma)`` and re-certifies the others
    exactly, which resets their reference. The margin ``m = 1000 eps kappa`` (1.6e-7
    for degree (2, 3, 3)) covers the rounding of the coefficients, which come from
    samples through inverse Bernstein matrices of norms product ``kappa``.

    **The axis.** On a cylinder whose axis control points stay exactly one point
    per w index, det J and its coefficients on the face u = 0 are zero before and
    after, and skipped by both certificates; the rule holds for the rest. If the
    axis moves apart (or the first certificate kept its face coefficients), every
    axis span (iu = 0) is re-certified, which decides the face rule
    (:meth:`BSplineSolid.axis_face_skipped`) exactly as the full certificate does.

    **References.** A span's reference is the lattice it was last certified on; at
    most 4 lattices are kept: beyond, the one fewest spans refer to (never the
    newest) is merged into the next newer, its spans' ``alpha`` growing by the
    slack ``max |Q_next - Q_old|`` (triangle inequality).

    **Agreement with the full certificate.** Every certification here evaluates
    each span's own polynomials (:meth:`BSplineSolid.det_bernstein` on a list of
    spans), the first one included. Positive here means positive there (the
    skipped spans' coefficients stay above rounding), except where the full
    certificate stops subdividing on its budget of coefficients (then it says
    undecided). A fold there is a sample <= 0, whose span cannot be skipped, so it
    is folded here. Spans with a sample <= 0 are not subdivided (that cannot prove
    them positive), so a folded frame's ``lower_bound`` may differ. At an interior
    knot of multiplicity equal to the degree (dV/d param jumps) the grid path of
    :meth:`BSplineSolid.jacobian_certificate` samples each span's closing node on
    the next span, and there the two can disagree; this monitor is exact there.

    Examples
    --------
    >>> import myosolid as ms
    >>> s = ms.cylinder(10.0, 50.0, shape=(4, 8, 6))
    >>> mon = FoldMonitor(s)
    >>> mon.report.status, mon.report.spans_checked == mon.spans_total
    ('positive', True)
    >>> cp = s.control_points.copy(); cp[1:] *= 1.001     # a small swelling
    >>> r = mon.check(s.with_control_points(cp))
    >>> r.status, r.spans_checked
    ('positive', 0)
    """

    def __init__(self, solid: BSplineSolid, *, max_refinements: int = 4) -> None:
        if not isinstance(solid, BSplineSolid):
            raise ParameterError(f"solid: got {type(solid).__name__}; need a BSplineSolid")
        try:
            depth = operator.index(max_refinements)
        except TypeError:
            raise ParameterError(f"max_refinements: got {max_refinements!r}; need an integer >= 0") from None
        if depth < 0:
            raise ParameterError(f"max_refinements: got {depth}; need an integer >= 0")
        self.max_refinements = depth
        self.bases = solid.bases
        self.topology = solid.topology
        self._degree = np.array(solid.degree)
        self._nsp = tuple(b.n_spans for b in solid.bases)
        self.spans_total = int(np.prod(self._nsp))
        self._spans = np.stack(np.unravel_index(np.arange(self.spans_total), self._nsp), axis=-1).astype(np.int64)
        self._axis = (self._spans[:, 0] == 0) if solid.topology == "cylinder" else np.zeros(self.spans_total, bool)
        self._nodes = solid.certificate_nodes()
        self._first = [BSplineSolid.span_functions(b) for b in solid.bases]
        self._fmap = [b.function_map for b in solid.bases]
        # p / (t_{i+p+1} - t_{i+1}) per unrolled derivative control point (0 where no span uses it)
        self._dscale = []
        for b in solid.bases:
            t, p = b.unrolled_knots, b.degree
            den = t[p + 1:p + b.function_map.size] - t[1:b.function_map.size]
            self._dscale.append(np.where(den > 0.0, p / np.where(den > 0.0, den, 1.0), 0.0))
        kappa = math.prod(float(np.abs(BSplineSolid.chebyshev_bernstein(3 * p)[1]).sum(axis=1).max())
                          for p in solid.degree)
        self._margin = _ROUNDING * kappa * float(np.finfo(np.float64).eps)
        self._bound = np.zeros(self.spans_total)
        self._size = np.zeros((self.spans_total, 3))      # A, B, C at the last certification
        self._slack = np.zeros((self.spans_total, 3))
        self._epoch = np.zeros(self.spans_total, dtype=np.int64)
        self._lattices: dict[int, FloatArray] = {}
        self._next = 0
        self._axis_skip = False
        self.checked_spans = self._spans
        ext = self._extended(solid)
        self.report = self._certify(solid, np.arange(self.spans_total), np.zeros(0, dtype=np.int64), np.zeros(0),
                                    ext, self._window_norms(ext[None])[0])

    # ------------------------------------------------------------------ frames
    def check(self, solid: BSplineSolid) -> FoldReport:
        """Certify a new frame: same bases and topology, new control points.

        Parameters
        ----------
        solid : BSplineSolid

        Returns
        -------
        FoldReport
            Also kept as :attr:`report`.
        """
        if not isinstance(solid, BSplineSolid):
            raise ParameterError(f"solid: got {type(solid).__name__}; need a BSplineSolid")
        if solid.topology != self.topology:
            raise ParameterError(f"solid: got topology {solid.topology!r}; need {self.topology!r} (the monitor's)")
        for a, (b, ref) in enumerate(zip(solid.bases, self.bases, strict=True)):
            if b != ref:
                raise ParameterError(f"solid: basis in {'uvw'[a]} differs from the monitor's ({b!r}, need {ref!r}); "
                                     "a new topology or refinement needs a new FoldMonitor")
        solid.require_finite()
        ext = self._extended(solid)
        live = sorted(self._lattices)
        norms = self._window_norms(np.stack([ext] + [ext - self._lattices[e] for e in live]))
        move = self._slack.copy()
        for i, e in enumerate(live):
            sel = self._epoch == e
            move[sel] += norms[i + 1][sel]
        (ca, cb, cc), (ma, mb, mc) = self._size.T, move.T
        delta = ma * (cb + mb) * (cc + mc) + ca * mb * (cc + mc) + ca * cb * mc   # (A+a)(B+b)(C+c) - ABC
        margin = self._margin * (ca + ma) * (cb + mb) * (cc + mc)
        redo = ~(self._bound - delta > margin)
        if self.topology == "cylinder":
            cp0 = solid.control_points[0]
            if not (self._axis_skip and bool(np.all(cp0 == cp0[:1]))):
                redo |= self._axis        # the face rule is decided on every axis span at once
        kept = np.flatnonzero(~redo)
        self.report = self._certify(solid, np.flatnonzero(redo), kept, (self._bound - delta)[kept], ext, norms[0])
        return self.report

    # --------------------------------------------------------------- internals
    def _extended(self, solid: BSplineSolid) -> FloatArray:
        """The unrolled lattice (periodic directions padded), on which every span's window is consecutive."""
        return np.ascontiguousarray(solid.control_points[np.ix_(*self._fmap)])

    def _window_norms(self, lattices: FloatArray) -> FloatArray:
        """Per lattice, span and direction a: ``max |Q^a|`` over the span's window of derivative control points.

        ``lattices`` has shape (E, m_u, m_v, m_w, 3) (unrolled lattices or their differences); returns (E, spans, 3).
        """
        e = lattices.shape[0]
        out = np.empty((e, self.spans_total, 3))
        for a in range(3):
            d = np.diff(lattices, axis=a + 1)
            shape = [1, 1, 1, 1]
            shape[a + 1] = -1
            norms = np.sqrt(np.einsum("...d,...d->...", d, d)) * self._dscale[a].reshape(shape)
            for b in range(3):
                norms = self._sliding_max(norms, b + 1, self._first[b], int(self._degree[b]) + (b != a))
            out[:, :, a] = norms.reshape(e, -1)
        return out

    @staticmethod
    def _sliding_max(x: FloatArray, axis: int, first: np.ndarray, width: int) -> FloatArray:
        """``max_{r < width} x[first[s] + r]`` along ``axis`` for every s (slices when the spans are consecutive)."""
        if first.size > 1 and np.all(np.diff(first) == 1):
            lo, n = int(first[0]), first.size
            index: list = [slice(None)] * x.ndim
            index[axis] = slice(lo, lo + n)
            out = x[tuple(index)].copy()
            for r in range(1, width):
                index[axis] = slice(lo + r, lo + r + n)
                np.maximum(out, x[tuple(index)], out=out)
            return out
        out = np.take(x, first, axis=axis)
        for r in range(1, width):
            np.maximum(out, np.take(x, first + r, axis=axis), out=out)
        return out

    def _bounds(self, solid: BSplineSolid, todo: np.ndarray, scale: float):
        """Exact certification of the spans ``todo`` (flat indices): sets their bounds; returns the smallest sample
        of each, where it is (flat node index) and whether the span is undecided; None when the axis-face rule
        fails on part of the axis (the caller then certifies every axis span)."""
        coef, det = solid.det_bernstein(self._spans[todo])
        axis = self._axis[todo]
        if np.any(axis):
            skipped = solid.axis_face_skipped(coef[axis], scale)
            if int(axis.sum()) == int(self._axis.sum()):
                self._axis_skip = skipped
            elif not skipped:
                return None
        skip = axis & self._axis_skip
        samples = det.copy()
        samples[axis, 0] = np.inf                 # det J = 0 on the axis itself (a cylinder's first u node)
        samples = samples.reshape(len(todo), int(np.prod(det.shape[1:])))
        arg = samples.argmin(axis=1)
        smin = samples[np.arange(len(todo)), arg]
        lower = np.empty(len(todo))
        undecided = np.zeros(len(todo), dtype=bool)
        fold = smin <= 0.0
        for group, depth in ((~fold, self.max_refinements), (fold, 0)):   # subdividing a fold cannot prove it
            if np.any(group):
                low, open_, _, _ = BSplineSolid.bernstein_bounds(coef[group], skip[group], max_refinements=depth)
                lower[group], undecided[group] = low, open_
        self._bound[todo] = lower
        return smin, arg, undecided

    def _certify(self, solid, todo, kept, kept_bounds, ext, size) -> FoldReport:
        """Certify the spans ``todo``, reset their reference to ``ext``, and report with the others' bounds."""
        scale = abs(solid.signed_volume()) or 1.0
        result = self._bounds(solid, todo, scale)
        if result is None:
            todo = np.union1d(todo, np.flatnonzero(self._axis))
            keep = ~self._axis[kept]
            kept, kept_bounds = kept[keep], kept_bounds[keep]
            result = self._bounds(solid, todo, scale)
        assert result is not None                 # every axis span at once always decides the face rule
        smin, arg, undecided = result
        if todo.size:
            e = self._next
            self._next += 1
            self._lattices[e] = ext
            self._epoch[todo] = e
            self._slack[todo] = 0.0
            self._size[todo] = size[todo]
            self._collect()
        self.checked_spans = self._spans[todo]
        fold = smin <= 0.0
        status = "folded" if np.any(fold) else ("undecided" if np.any(undecided) else "positive")
        bounds = np.concatenate([self._bound[todo], kept_bounds])
        where = None
        if todo.size:
            worst = int(np.argmin(smin))
            iu, iv, iw = self._spans[todo[worst]]
            a, b, c = np.unravel_index(int(arg[worst]), tuple(3 * self._degree))
            where = (float(self._nodes[0][iu, a]), float(self._nodes[1][iv, b]), float(self._nodes[2][iw, c]))
        folded = tuple((int(iu), int(iv), int(iw)) for iu, iv, iw in self._spans[np.sort(todo[fold])])
        return FoldReport(status, float(bounds.min()) / scale, where, int(todo.size), self.spans_total, folded)

    def _collect(self) -> None:
        """Forget lattices no span refers to; beyond ``_MAX_EPOCHS``, merge the one fewest spans refer to (not the
        newest) into the next newer, adding the distance between them to those spans' slack."""
        ids, counts = np.unique(self._epoch, return_counts=True)
        for e in [e for e in self._lattices if e not in set(ids.tolist())]:
            del self._lattices[e]
        while len(ids) > _MAX_EPOCHS:
            k = int(np.argmin(counts[:-1]))
            old, new = int(ids[k]), int(ids[k + 1])
            sel = self._epoch == old
            diff = (self._lattices[new] - self._lattices[old])[None]
            self._slack[sel] += self._window_norms(diff)[0][sel]
            self._epoch[sel] = new
            del self._lattices[old]
            counts[k + 1] += counts[k]
            ids, counts = np.delete(ids, k), np.delete(counts, k)
