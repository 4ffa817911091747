"""One-dimensional bases against the textbook recursion and scipy.interpolate.BSpline."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from oracles import naive_basis_row, normalise, periodic_unrolled
from scipy.interpolate import BSpline

import myosolid as ms


def _open_knots(rng, n, p, clamped=True):
    m = n - p + 1
    core = np.concatenate([[0.0], np.sort(rng.random(m - 2)), [1.0]])
    if clamped:
        return np.concatenate([[0.0] * p, core, [1.0] * p])
    return np.concatenate([-np.sort(rng.random(p))[::-1], core, 1 + np.sort(rng.random(p))])


class TestBSplineBasis:
    @pytest.mark.parametrize("p", [1, 2, 3, 4, 5])
    @pytest.mark.parametrize("clamped", [True, False])
    def test_values_and_derivatives_match_scipy(self, p, clamped):
        rng = np.random.default_rng(p)
        n = p + 6
        t = _open_knots(rng, n, p, clamped) * 4.0 - 1.0  # any domain: parameters are normalised
        b = ms.BSplineBasis(p, t)
        x = np.concatenate([rng.random(200), [0.0, 1.0]])
        tn = normalise(t, t[p], t[n])
        for r in range(min(p, 3) + 1):
            ref = np.stack([BSpline(tn, np.eye(n)[i], p).derivative(r)(x) if r else BSpline(tn, np.eye(n)[i], p)(x)
                            for i in range(n)], axis=1)
            assert np.abs(b.dense(x, r) - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())

    @pytest.mark.parametrize("p", [1, 2, 3])
    def test_periodic_matches_textbook_recursion(self, p):
        rng = np.random.default_rng(10 + p)
        n = p + 5
        t = np.concatenate([[0.0], np.sort(rng.random(n - 1)), [1.0]]) * 2 + 3
        b = ms.BSplineBasis(p, t, periodic=True)
        x = np.concatenate([rng.random(60), [0.0, 0.999999999, 1.0]])
        got = b.dense(x)
        ref = np.array([naive_basis_row(t, p, True, xi) for xi in x])
        assert np.abs(got - ref).max() < 1e-13

    def test_open_matches_textbook_recursion_with_multiplicity(self):
        t = np.array([0, 0, 0, 1, 1, 2, 3, 3, 3], dtype=float)  # double interior knot, degree 2
        b = ms.BSplineBasis(2, t)
        x = np.linspace(0, 1, 41)
        ref = np.array([naive_basis_row(t, 2, False, xi) for xi in x])
        assert np.abs(b.dense(x) - ref).max() < 1e-14

    @settings(max_examples=40, deadline=None)
    @given(p=st.integers(1, 5), extra=st.integers(0, 6), seed=st.integers(0, 2**31 - 1),
           periodic=st.booleans())
    def test_partition_of_unity(self, p, extra, seed, periodic):
        rng = np.random.default_rng(seed)
        n = p + 1 + extra
        if periodic:
            t = np.concatenate([[0.0], np.sort(rng.random(n - 1)), [1.0]])
            assume(np.min(np.diff(t)) > 1e-9)   # a rejected example, not a silent pass
        else:
            t = _open_knots(rng, n, p)
        b = ms.BSplineBasis(p, t, periodic=periodic)
        x = rng.random(50)
        vals, idx = b.evaluate(x, 1)
        assert np.allclose(vals[0].sum(axis=1), 1.0, atol=1e-13)
        assert np.allclose(vals[1].sum(axis=1), 0.0, atol=1e-9 * max(1.0, np.abs(vals[1]).max()))
        assert vals[0].min() >= -1e-15

    def test_periodic_seam_continuity(self):
        b = ms.BSplineBasis(3, ms.uniform_knots(8, 3, periodic=True), periodic=True)
        eps = 1e-9
        for r in range(3):
            lo, hi = b.dense([1 - eps], r)[0], b.dense([eps], r)[0]
            scale = max(1.0, np.abs(lo).max())
            assert np.abs(lo - hi).max() < 1e-5 * scale  # continuous up to C2 for a cubic
        assert np.array_equal(b.dense([1.0]), b.dense([0.0]))

    def test_maxima_are_maxima(self):
        rng = np.random.default_rng(3)
        for p, periodic in [(2, False), (3, False), (3, True), (4, True), (1, False)]:
            n = p + 6
            t = _open_knots(rng, n, p) if not periodic else np.concatenate([[0], np.sort(rng.random(n - 1)), [1]])
            b = ms.BSplineBasis(p, t, periodic=periodic)
            xm = b.maxima()
            dense = np.linspace(0, 1, 200001)
            table = b.dense(dense)
            at_max = b.dense(xm)
            for j in range(n):
                assert at_max[j, j] >= table[:, j].max() - 1e-12
                if p >= 2 and 0 < xm[j] < 1:
                    d1 = b.dense([xm[j]], 1)[0, j]
                    kink = np.any(np.abs(b.normalised_knots - xm[j]) < 1e-12)
                    assert kink or abs(d1) < 1e-8

    def test_maxima_uniform_cubic_are_support_centres(self):
        b = ms.BSplineBasis(3, ms.uniform_knots(10, 3, periodic=True), periodic=True)
        centres = (np.arange(10) + 2.0) / 10 % 1.0  # support [j, j+4]/10, centre (j+2)/10
        assert np.abs(b.maxima() - centres).max() < 1e-13
        clamped = ms.BSplineBasis(3, ms.uniform_knots(10, 3))
        xm = clamped.maxima()
        assert xm[0] == 0.0 and xm[-1] == 1.0

    def test_greville(self):
        b = ms.BSplineBasis(2, [0, 0, 0, 1, 3, 4, 4, 4])
        assert np.allclose(b.greville(), np.array([0, 0.5, 2, 3.5, 4]) / 4)
        per = ms.BSplineBasis(2, ms.uniform_knots(6, 2, periodic=True), periodic=True)
        ext, fmap, n = periodic_unrolled(per.knots, 2)
        # function j starts at t_j: its Greville point is (t_{j+1} + t_{j+2}) / 2
        assert np.allclose(per.greville(), ((np.arange(6) + 1.5) / 6) % 1.0)

    def test_transfer_matrix_is_exact(self):
        b = ms.BSplineBasis(3, ms.uniform_knots(7, 3))
        fine = b.with_knots_inserted([0.1, 0.33, 0.33, 0.9]).elevated(1)
        a = ms.transfer_matrix(b, fine)
        x = np.linspace(0, 1, 101)
        assert np.abs(fine.dense(x) @ a - b.dense(x)).max() < 1e-12

    def test_transfer_matrix_refuses_a_smaller_space(self):
        b = ms.BSplineBasis(3, ms.uniform_knots(9, 3))
        coarse = ms.BSplineBasis(3, ms.uniform_knots(5, 3))
        with pytest.raises(ms.ParameterError) as info:
            ms.transfer_matrix(b, coarse)
        assert info.value.code == "TRANSFER_NOT_EXACT"


class TestReversed:
    @pytest.mark.parametrize("p", [1, 2, 3, 4])
    @pytest.mark.parametrize("periodic", [True, False])
    def test_reversed_basis_is_this_one_run_the_other_way(self, p, periodic):
        """Function j of the reversed basis at 1 - x is function order[j] of this one at x, against the textbook
        recursion on the original knots (non-uniform, any domain)."""
        rng = np.random.default_rng(20 + p)
        n = p + 6
        if periodic:
            t = np.concatenate([[0.0], np.sort(rng.random(n - 1)), [1.0]]) * 2 + 3
        else:
            t = _open_knots(rng, n, p) * 4.0 - 1.0
        b = ms.BSplineBasis(p, t, periodic=periodic)
        rev, order = b.reversed()
        assert sorted(order.tolist()) == list(range(n)) and rev.n == n and rev.periodic == periodic
        x = np.concatenate([rng.random(80), [0.0, 0.5]])
        ref = np.array([naive_basis_row(t, p, periodic, xi) for xi in x])
        assert np.abs(rev.dense(1.0 - x) - ref[:, order]).max() < 1e-12

    def test_reversed_solid_is_the_same_solid(self):
        cyl = ms.cylinder(10.0, 50.0, shape=(4, 9, 7), degree=(2, 3, 3))
        rng = np.random.default_rng(4)
        noise = rng.normal(scale=0.3, size=cyl.control_points.shape)
        noise[0] = 0.0                                  # the axis stays one point a w
        bent = cyl.with_control_points(cyl.control_points + noise)
        assert bent.jacobian_certificate().status == "positive"
        pts = rng.random((500, 3))
        for axes, sign in (((1, 2), "positive"), ((2,), "negative")):
            rev, orders = bent.reversed(axes)
            q = pts.copy()
            for a in axes:
                q[:, a] = (1.0 - q[:, a]) % 1.0 if bent.periodic[a] else 1.0 - q[:, a]
            assert np.abs(rev.evaluate(q) - bent.evaluate(pts)).max() < 1e-12
            assert orders[0] is None and all((orders[a] is None) == (a not in axes) for a in range(3))
            assert rev.jacobian_certificate().status == sign     # one reversed parameter turns det J's sign


class TestBasisErrors:
    def test_degree_zero(self):
        with pytest.raises(ms.ParameterError, match=r"degree in w\b") as info:
            ms.BSplineBasis(0, [0, 1], axis="w")
        assert info.value.code == "DEGREE_INVALID"

    def test_too_few_knots(self):
        with pytest.raises(ms.KnotError, match=r"knots in v\b") as info:
            ms.BSplineBasis(3, [0, 0, 0, 1, 1, 1], axis="v")
        assert info.value.code == "KNOT_COUNT"

    def test_decreasing(self):
        with pytest.raises(ms.KnotError, match=r"knots in u\b.* index 4\b") as info:
            ms.BSplineBasis(2, [0, 0, 0, 0.6, 0.5, 1, 1, 1])
        assert info.value.code == "KNOT_DECREASING"

    def test_non_finite(self):
        with pytest.raises(ms.KnotError, match=r"knot 3\b") as info:
            ms.BSplineBasis(2, [0, 0, 0, np.nan, 1, 1, 1])
        assert info.value.code == "KNOT_NOT_FINITE"

    def test_multiplicity(self):
        with pytest.raises(ms.KnotError, match=r"knot 0\.5\b") as info:
            ms.BSplineBasis(2, [0, 0, 0, 0.5, 0.5, 0.5, 1, 1, 1])
        assert info.value.code == "KNOT_MULTIPLICITY"
        with pytest.raises(ms.KnotError, match=r"knot 0\.5\b") as info:
            ms.BSplineBasis(2, [0, 0.5, 0.5, 0.5, 1.0], periodic=True)
        assert info.value.code == "KNOT_MULTIPLICITY"

    def test_empty_domain(self):
        with pytest.raises(ms.KnotError) as info:
            ms.BSplineBasis(1, [0, 1, 1, 1, 2], axis="u")
        assert info.value.code == "KNOT_DOMAIN_EMPTY"

    def test_periodic_too_few(self):
        with pytest.raises(ms.KnotError) as info:
            ms.BSplineBasis(2, [0, 0.5, 1], periodic=True)
        assert info.value.code == "KNOT_COUNT"

    def test_parameters_out_of_domain(self):
        b = ms.BSplineBasis(2, ms.uniform_knots(4, 2))
        with pytest.raises(ms.ParameterError, match=r"parameters in u\b") as info:
            b.evaluate([-0.5, 1.0])
        assert info.value.code == "PARAMETER_OUT_OF_DOMAIN"
        with pytest.raises(ms.ParameterError) as info:
            b.evaluate([np.inf])
        assert info.value.code == "PARAMETER_NOT_FINITE"
