"""The fold monitor against the full certificate, dense sampling of det J and a brute-force motion bound.

Oracles: ``BSplineSolid.jacobian_certificate`` (its status, ``where`` and ``lower_bound``), the per-span bounds it
is made of (``det_bernstein`` on every span, ``bernstein_bounds``: tied to the certificate's ``lower_bound`` below),
det J sampled with ``det_jacobian`` (the compiled point kernel), Bernstein polynomials evaluated from their
definition, and the derivative control points of the motion bound written out index by index.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

import myosolid as ms
from myosolid import BSplineSolid

ROOT = Path(__file__).resolve().parents[1]
VHM = ROOT / "muscles" / "vhm-right-soleus" / "vhm-right-soleus.myosolid.json"


@pytest.fixture(scope="module")
def vhm() -> BSplineSolid:
    return ms.load(VHM).solids["whole"].solid


def smooth_field(cp: np.ndarray, phase: float) -> np.ndarray:
    """A smooth vector field of unit size over the lattice's bounding box."""
    pts = cp.reshape(-1, 3)
    y = (cp - pts.min(axis=0)) / np.ptp(pts, axis=0)
    return np.stack([np.sin(2 * np.pi * (y[..., 2] + 0.1 * phase)),
                     np.cos(2 * np.pi * (y[..., 0] + y[..., 2]) + 0.2 * phase),
                     np.sin(np.pi * (y[..., 1] - y[..., 2]) + 0.3 * phase)], axis=-1)


def moved(solid: BSplineSolid, disp: np.ndarray) -> BSplineSolid:
    """The solid with its control points displaced; a cylinder's axis moves as one point per w index."""
    disp = disp.copy()
    if solid.topology == "cylinder":
        disp[0] = disp[0, :1]
    cp = solid.control_points + disp
    if solid.topology == "cylinder":
        assert np.all(cp[0] == cp[0, :1])
    return solid.with_control_points(cp)


def status_of(cert) -> str:
    """The full certificate's status in the monitor's words (a left-handed solid is folded there)."""
    return "folded" if cert.status == "negative" else cert.status


def all_spans(solid: BSplineSolid) -> np.ndarray:
    nsp = [b.n_spans for b in solid.bases]
    return np.stack(np.unravel_index(np.arange(int(np.prod(nsp))), nsp), axis=-1)


def span_bounds(solid: BSplineSolid) -> np.ndarray:
    """The full certificate's lower bound of every span (C order), from the pieces it is made of."""
    coef, _ = solid.det_bernstein()
    axis = all_spans(solid)[:, 0] == 0
    scale = abs(solid.signed_volume())
    axis &= solid.axis_face_skipped(coef[axis], scale)
    cert = solid.jacobian_certificate()
    # the same computation as the certificate's, which does not subdivide once a sample is negative
    low, _, _, _ = BSplineSolid.bernstein_bounds(coef, axis, max_refinements=0 if cert.min_sampled <= 0 else 4)
    assert low.min() / scale == cert.lower_bound
    return low


def spans_containing(solid: BSplineSolid, where) -> set:
    """Every span (iu, iv, iw) whose closed box holds the parameters ``where``."""
    per = []
    for b, x in zip(solid.bases, where, strict=True):
        br = b.breakpoints
        hit = np.flatnonzero((br[:-1] <= x + 1e-12) & (x - 1e-12 <= br[1:]))
        if b.periodic and (x <= 1e-12 or x >= 1 - 1e-12):
            hit = np.union1d(hit, [0, br.size - 2])
        per.append(hit.tolist())
    return set(itertools.product(*per))


def bernstein_value(coef: np.ndarray, t) -> float:
    """A tensor-product Bernstein polynomial at local parameters t, from the definition."""
    out = coef
    for a in range(3):
        m = coef.shape[a] - 1
        row = np.array([math.comb(m, i) * t[a] ** i * (1 - t[a]) ** (m - i) for i in range(m + 1)])
        out = np.tensordot(row, out, axes=(0, 0))
    return float(out)


def brute_motion_bound(solid: BSplineSolid, then: np.ndarray, now: np.ndarray) -> np.ndarray:
    """Per span, (A+a)(B+b)(C+c) - ABC written out: the derivative control points of each span's window, one by
    one, through each basis's own evaluation (which control points a span uses) and its unrolled knots."""
    out = []
    windows, knots, starts = [], [], []
    for b in solid.bases:
        br = b.breakpoints
        mid = 0.5 * (br[:-1] + br[1:])
        windows.append(b.evaluate(mid)[1])                         # (n_spans, p + 1) control point indices
        t = b.unrolled_knots
        starts.append([int(np.searchsorted(t, m, side="right")) - 1 - b.degree for m in mid])
        knots.append(t)
    deg = solid.degree
    for iu, iv, iw in all_spans(solid):
        span = (iu, iv, iw)
        size, move = [], []
        for a in range(3):
            big, small = 0.0, 0.0
            idx = [windows[0][iu], windows[1][iv], windows[2][iw]]
            for r in range(deg[a]):                               # Q^a_{first + r}: between functions r and r + 1
                m = starts[a][span[a]] + r
                den = knots[a][m + deg[a] + 1] - knots[a][m + 1]
                lo, hi = list(idx), list(idx)
                lo[a], hi[a] = idx[a][r:r + 1], idx[a][r + 1:r + 2]
                for cps in (then, now):
                    q = deg[a] * (cps[np.ix_(*hi)] - cps[np.ix_(*lo)]) / den
                    if cps is then:
                        big = max(big, float(np.linalg.norm(q, axis=-1).max()))
                        q_then = q
                small = max(small, float(np.linalg.norm(q - q_then, axis=-1).max()))
            size.append(big)
            move.append(small)
        (a_, b_, c_), (da, db, dc) = size, move
        out.append((a_ + da) * (b_ + db) * (c_ + dc) - a_ * b_ * c_)
    return np.array(out)


class TestCertificatePieces:
    """The public pieces of the certificate (``_solid``) that the monitor is built from."""

    def test_subset_matches_the_grid_path_and_the_point_kernel(self, vhm):
        rng = np.random.default_rng(0)
        spans = all_spans(vhm)
        pick = np.sort(rng.choice(len(spans), 60, replace=False))
        coef_all, samples_all = vhm.det_bernstein()
        coef, samples = vhm.det_bernstein(spans[pick])
        assert coef.shape == (60, 6, 9, 9) and samples.shape == coef.shape
        assert np.abs(samples - samples_all[pick]).max() < 1e-12 * np.abs(samples_all).max()
        assert np.abs(coef - coef_all[pick]).max() < 1e-8 * np.abs(coef_all).max()
        nodes = vhm.certificate_nodes()
        for s in (0, 17, 59):
            iu, iv, iw = spans[pick[s]]
            grid = np.stack(np.meshgrid(nodes[0][iu], nodes[1][iv], nodes[2][iw], indexing="ij"), axis=-1)
            ref = vhm.det_jacobian(grid)
            assert np.abs(samples[s] - ref).max() < 1e-11 * np.abs(ref).max()

    def test_coefficients_are_det_j_inside_the_span(self):
        rng = np.random.default_rng(1)
        s = ms.cylinder(10.0, 40.0, shape=(4, 8, 6), degree=(2, 3, 3))
        s = moved(s, rng.normal(scale=0.4, size=s.control_points.shape))
        spans = all_spans(s)
        coef, _ = s.det_bernstein(spans)
        for n in rng.choice(len(spans), 8, replace=False):
            t = rng.random(3)
            x = [b.breakpoints[i] + (b.breakpoints[i + 1] - b.breakpoints[i]) * ti
                 for b, i, ti in zip(s.bases, spans[n], t, strict=True)]
            ref = s.det_jacobian(np.array([x]))[0]
            assert abs(bernstein_value(coef[n], t) - ref) < 1e-9 * abs(ref)

    def test_a_span_is_its_own_polynomial_at_a_c0_knot(self):
        # w has a knot of multiplicity 2 = degree at 0.5 and the lattice kinks there: dV/dw jumps. The subset path
        # evaluates each span's own polynomial up to its closing node (the grid path takes that node from the next
        # span, which is only right where the first derivatives are continuous).
        kw = [0, 0, 0, 0.5, 0.5, 1, 1, 1]
        cp = np.zeros((2, 2, 5, 3))
        for i, j, k in itertools.product(range(2), range(2), range(5)):
            cp[i, j, k] = [i, j, (0.0, 0.45, 0.5, 0.9, 1.0)[k]]
        s = BSplineSolid(degree=(1, 1, 2), knots=([0, 0, 1, 1], [0, 0, 1, 1], kw), control_points=cp)
        coef, _ = s.det_bernstein([[0, 0, 0], [0, 0, 1]])
        for span, w in ((0, 0.45), (1, 0.95)):
            t = (0.3, 0.6, (w - 0.5 * span) / 0.5)
            ref = s.det_jacobian(np.array([[0.3, 0.6, w]]))[0]
            assert abs(bernstein_value(coef[span], t) - ref) < 1e-12

    def test_bounds_per_span(self):
        rng = np.random.default_rng(2)
        s = ms.box((10.0, 20.0, 30.0), shape=(5, 5, 6), degree=(2, 3, 2))
        s = moved(s, rng.normal(scale=0.6, size=s.control_points.shape))
        coef, samples = s.det_bernstein()
        low, undecided, depth, where = BSplineSolid.bernstein_bounds(coef)
        cert = s.jacobian_certificate()
        assert cert.status == "folded" and samples.min() < 0
        # a negative sample decides: the certificate reports the bound without subdividing for it
        low0, _, depth0, _ = BSplineSolid.bernstein_bounds(coef, max_refinements=0)
        assert low0.min() / s.volume() == cert.lower_bound and depth0 == cert.refinements == 0
        assert depth > 0 and np.all(low >= low0)                 # subdividing only tightens the bound
        assert low.shape == undecided.shape == (len(coef),) and where.shape == (len(coef), 3)
        assert np.all(low <= samples.reshape(len(coef), -1).min(axis=1) + 1e-12)
        assert np.all((where >= 0.0) & (where <= 1.0))
        spans = all_spans(s)
        for n in rng.choice(len(spans), 6, replace=False):      # a bound on dense samples of det J in the span
            g = [b.breakpoints[i] + (b.breakpoints[i + 1] - b.breakpoints[i]) * np.linspace(0, 1, 9)
                 for b, i in zip(s.bases, spans[n], strict=True)]
            dense = s.det_jacobian(np.stack(np.meshgrid(*g, indexing="ij"), axis=-1))
            assert low[n] <= dense.min() + 1e-9 * abs(dense).max()

    def test_subdivision_is_tracked_to_its_block(self):
        c = np.ones((3, 3, 3, 3))
        c[1, 1, 1, 1] = -0.1                 # positive polynomial, negative coefficient: needs one subdivision
        c[2, 0, 0, 0] = -1.0                 # a negative vertex value: a real minimum at the corner
        low, undecided, depth, where = BSplineSolid.bernstein_bounds(c, max_refinements=3)
        assert low[0] == 1.0 and not undecided[0] and np.array_equal(where[0], [0, 0, 0])
        assert 0.0 < low[1] < 1.0 and not undecided[1]
        assert low[2] == -1.0 and undecided[2] and np.array_equal(where[2], [0, 0, 0])
        assert depth == 3
        none = BSplineSolid.bernstein_bounds(np.zeros((0, 3, 3, 3)))
        assert none[0].shape == (0,) and none[2] == 0

    def test_span_functions_are_the_basis_own(self):
        for b in ms.cylinder(shape=(4, 9, 7), degree=(2, 3, 3)).bases:
            br = b.breakpoints
            first = BSplineSolid.span_functions(b)
            idx = b.evaluate(0.5 * (br[:-1] + br[1:]))[1]
            assert np.array_equal(b.function_map[first[:, None] + np.arange(b.degree + 1)], idx)

    def test_span_indices_are_checked(self, vhm):
        with pytest.raises(ms.ParameterError, match=r"spans: got \(3, 0, 0\); need 0 <= \(iu, iv, iw\) < "):
            vhm.det_bernstein([[3, 0, 0]])
        with pytest.raises(ms.ParameterError, match="need integer span indices"):
            vhm.det_bernstein([[0.5, 0, 0]])
        coef, samples = vhm.det_bernstein(np.zeros((0, 3), dtype=int))
        assert coef.shape == samples.shape == (0, 6, 9, 9)


class TestMotionBound:
    def test_no_coefficient_moves_more_than_the_bound(self):
        """The inequality behind the skip rule, with every index written out: |c_now - c_then| <= D per span."""
        rng = np.random.default_rng(3)
        for s in (ms.cylinder(10.0, 40.0, shape=(4, 8, 5), degree=(2, 3, 3)),
                  ms.box((10.0, 20.0, 30.0), shape=(4, 5, 5), degree=(2, 3, 2))):
            then = moved(s, rng.normal(scale=0.3, size=s.control_points.shape))
            for scale in (0.01, 0.3):
                now = moved(then, rng.normal(scale=scale, size=s.control_points.shape))
                bound = brute_motion_bound(s, then.control_points, now.control_points)
                change = np.abs(now.det_bernstein()[0] - then.det_bernstein()[0]).reshape(len(bound), -1).max(axis=1)
                assert np.all(change <= bound * (1 + 1e-9))
                assert (change / bound).max() > 0.05           # and not a vacuous one


class TestFoldMonitor:
    def test_vhm_small_motions_agree_with_the_full_certificate(self, vhm):
        mon = ms.FoldMonitor(vhm)
        assert mon.report.spans_checked == mon.spans_total == 2160
        assert mon.report.status == status_of(vhm.jacobian_certificate())
        checked = []
        for f in range(30):
            frame = moved(vhm, 0.05 * smooth_field(vhm.control_points, f))
            r = mon.check(frame)
            cert = frame.jacobian_certificate()
            assert r.status == status_of(cert), f
            assert r.spans_total == 2160 and mon.checked_spans.shape == (r.spans_checked, 3)
            assert r.lower_bound <= cert.lower_bound * (1 + 1e-6)
            checked.append(r.spans_checked)
        assert sum(c < 0.1 * 2160 for c in checked) >= 25, checked    # most frames re-certify under a tenth

    def test_vhm_drag_through_a_neighbour_folds(self, vhm):
        mon = ms.FoldMonitor(vhm)
        cp = vhm.control_points
        disp = np.zeros(cp.shape)
        disp[2, 6, 15] = 3.0 * (cp[3, 6, 15] - cp[2, 6, 15])          # an interior point dragged through its neighbour
        frame = moved(vhm, disp)
        cert = frame.jacobian_certificate()
        assert cert.status == "folded"
        r = mon.check(frame)
        assert r.status == "folded" and r.folded_spans
        assert spans_containing(frame, cert.where) <= set(r.folded_spans)
        assert frame.det_jacobian(np.array([r.where]))[0] == pytest.approx(cert.min_sampled * frame.volume(),
                                                                          rel=1e-9)
        assert r.spans_checked < r.spans_total
        back = mon.check(moved(vhm, 0.01 * smooth_field(cp, 0.0)))        # released: positive again
        assert back.status == "positive" and back.folded_spans == ()

    def test_vhm_undecided_when_the_certificate_is(self, vhm):
        mon = ms.FoldMonitor(vhm)
        cp = vhm.control_points
        disp = np.zeros(cp.shape)
        disp[2, 6, 15] = 3.0 * (cp[2, 6, 16] - cp[2, 6, 15])          # along the fibre, just short of a fold
        frame = moved(vhm, disp)
        assert frame.jacobian_certificate().status == "undecided"
        r = mon.check(frame)
        assert r.status == "undecided" and r.folded_spans == () and r.lower_bound <= 0.0

    @pytest.mark.parametrize("make", [
        lambda: ms.cylinder(10.0, 50.0, shape=(4, 8, 6), degree=(2, 3, 3)),
        lambda: ms.box((10.0, 20.0, 30.0), shape=(5, 5, 6), degree=(2, 3, 2)),
        lambda: ms.tube(5.0, 10.0, 40.0, shape=(3, 8, 5), degree=(2, 3, 3)),
    ], ids=["cylinder", "box", "tube"])
    def test_synthetic_solids_drag_to_a_fold_and_back(self, make):
        """An interior point pulled step by step through its neighbour and back: statuses agree every frame, the
        fold is found in the span the certificate points at, and no skipped span is non-positive."""
        s = make()
        mon = ms.FoldMonitor(s)
        cp = s.control_points
        i, j, k = 1, 2, cp.shape[2] // 2
        pull = cp[i + 1, j, k] - cp[i, j, k]
        statuses = []
        for step in list(range(0, 13)) + list(range(12, -1, -2)):
            disp = 0.02 * smooth_field(cp, step)
            disp[i, j, k] += 0.25 * step * pull
            frame = moved(s, disp)
            cert = frame.jacobian_certificate()
            r = mon.check(frame)
            assert r.status == status_of(cert), step
            if cert.status == "folded":
                assert spans_containing(frame, cert.where) <= set(r.folded_spans)
            skipped = np.ones(r.spans_total, dtype=bool)
            skipped[np.ravel_multi_index(mon.checked_spans.T, [b.n_spans for b in s.bases])] = False
            assert np.all(span_bounds(frame)[skipped] > 0.0), step
            statuses.append(r.status)
        assert "folded" in statuses and statuses[0] == statuses[-1] == "positive"

    def test_skipped_spans_stay_positive_on_vhm(self, vhm):
        """The skip rule against the exact bounds of every span, on motions large enough to bring spans near it."""
        mon = ms.FoldMonitor(vhm)
        nsp = [b.n_spans for b in vhm.bases]
        rng = np.random.default_rng(4)
        near = 0
        for f in range(6):
            frame = moved(vhm, 0.3 * smooth_field(vhm.control_points, 3 * f) + rng.normal(scale=0.02,
                                                                                       size=vhm.control_points.shape))
            r = mon.check(frame)
            skipped = np.ones(r.spans_total, dtype=bool)
            skipped[np.ravel_multi_index(mon.checked_spans.T, nsp)] = False
            exact = span_bounds(frame)
            assert np.all(exact[skipped] > 0.0), f
            assert r.status == status_of(frame.jacobian_certificate())
            near += int(np.sum(~skipped & (exact > 0)))
        assert near > 0          # spans were close enough to the rule to be re-certified while still positive

    @pytest.mark.parametrize("offset", [0.5, 1e-5])
    def test_an_axis_that_comes_apart_is_certified_again(self, offset):
        s = ms.cylinder(10.0, 50.0, shape=(4, 8, 6), degree=(2, 3, 3))
        mon = ms.FoldMonitor(s)
        cp = s.control_points.copy()
        cp[0, 3, 2] += [offset, 0.0, 0.0]           # one axis point leaves the axis: the face rule no longer holds
        frame = BSplineSolid.from_bases(s.bases, cp, "cylinder")
        r = mon.check(frame)
        n_axis = s.bases[1].n_spans * s.bases[2].n_spans
        assert r.spans_checked >= n_axis and np.all(np.isin(np.arange(n_axis), np.ravel_multi_index(
            mon.checked_spans.T, [b.n_spans for b in s.bases])))
        assert r.status == status_of(frame.jacobian_certificate()) != "positive"
        again = mon.check(s)                        # back together: certified again, positive
        assert again.status == "positive" and again.spans_checked >= n_axis

    def test_a_still_frame_checks_nothing(self):
        s = ms.cylinder(10.0, 50.0, shape=(4, 8, 6))
        mon = ms.FoldMonitor(s)
        r = mon.check(s.with_control_points(s.control_points))
        assert r.status == "positive" and r.spans_checked == 0 and r.where is None
        assert 0.0 < r.lower_bound <= s.jacobian_certificate().lower_bound * (1 + 1e-6)

    def test_a_mirrored_solid_is_folded(self):
        s = ms.box(shape=(4, 4, 4))
        mirror = s.transformed(np.diag([-1.0, 1.0, 1.0]))
        assert mirror.jacobian_certificate().status == "negative"
        mon = ms.FoldMonitor(s)
        r = mon.check(mirror)
        assert r.status == "folded" and len(r.folded_spans) == r.spans_total and not r.positive

    def test_inputs_are_checked(self):
        s = ms.cylinder(10.0, 50.0, shape=(4, 8, 6))
        with pytest.raises(ms.ParameterError, match="solid: got ndarray; need a BSplineSolid"):
            ms.FoldMonitor(s.control_points)
        with pytest.raises(ms.ParameterError, match="max_refinements: got -1; need an integer >= 0"):
            ms.FoldMonitor(s, max_refinements=-1)
        with pytest.raises(ms.ParameterError, match="max_refinements: got 'a'; need an integer >= 0"):
            ms.FoldMonitor(s, max_refinements="a")
        mon = ms.FoldMonitor(s)
        with pytest.raises(ms.ParameterError, match="solid: got list; need a BSplineSolid"):
            mon.check([])
        with pytest.raises(ms.ParameterError, match="basis in w differs from the monitor's"):
            mon.check(s.insert_knots("w", [0.5]))
        with pytest.raises(ms.ParameterError, match="solid: got topology 'box'; need 'cylinder'"):
            mon.check(s.subvolume(v=(0.0, 0.5)))


class TestFoldReport:
    def test_fields(self):
        r = ms.FoldReport("positive", 0.1, None, 0, 10, ())
        assert r.positive and not ms.FoldReport("undecided", -0.1, (0.0, 0.0, 0.0), 1, 10, ()).positive
        with pytest.raises(AttributeError):
            r.status = "folded"  # type: ignore[misc]


def test_the_full_certificate_at_a_c0_knot():
    """A knot of multiplicity = degree where dV/dw jumps: the full certificate's bound is that of each span's
    own polynomial (dense sampling of det J on either side of the knot as the oracle)."""
    kw = [0, 0, 0, 0.5, 0.5, 1, 1, 1]
    cp = np.zeros((2, 2, 5, 3))
    for i, j, k in itertools.product(range(2), range(2), range(5)):
        cp[i, j, k] = [i, j, (0.0, 0.45, 0.5, 0.9, 1.0)[k]]
    s = BSplineSolid(degree=(1, 1, 2), knots=([0, 0, 1, 1], [0, 0, 1, 1], kw), control_points=cp)
    cert = s.jacobian_certificate()
    w = np.concatenate([np.linspace(0.0, 0.5 - 1e-12, 200), np.linspace(0.5 + 1e-12, 1.0, 200)])
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 5), w, indexing="ij"), -1)
    dense_min = s.det_jacobian(grid.reshape(-1, 3)).min() / s.volume()
    assert cert.status == "positive"
    assert cert.lower_bound <= dense_min + 1e-12 and cert.lower_bound >= 0.5 * dense_min
