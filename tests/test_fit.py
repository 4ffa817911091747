"""Partitioned interpolating fit: against a dense Kronecker solve, self-fits, kept factorisation."""

import numpy as np
import pytest
import scipy.linalg
from oracles import basis_maximum, random_solid

import myosolid as ms
from myosolid._fit import Fit, default_bases


def _perturbed(solid, rng, scale=0.2):
    cp = solid.control_points + rng.normal(scale=scale, size=solid.control_points.shape)
    if solid.topology == "cylinder":
        cp[0] = cp[0, :1]
    return solid.with_control_points(cp)


SOLIDS = {
    "cylinder": lambda: ms.cylinder(10.0, 50.0, shape=(4, 12, 10)),
    "cylinder-quadratic": lambda: ms.cylinder(10.0, 50.0, shape=(5, 9, 7), degree=(2, 3, 2)),
    "tube": lambda: ms.tube(5.0, 9.0, 40.0, shape=(4, 10, 6)),
    "box": lambda: ms.box((3.0, 4.0, 5.0), shape=(5, 6, 7), degree=(3, 2, 3)),
}


class TestFit:
    @pytest.mark.parametrize("name", SOLIDS)
    def test_fitting_a_solids_own_samples_gives_back_its_control_points(self, name):
        s = _perturbed(SOLIDS[name](), np.random.default_rng(0))
        fit = Fit.for_solid(s)
        for method in ("partitioned", "kronecker"):
            cp = fit.refit(s.evaluate(fit.sample_parameters), method=method)
            assert np.abs(cp - s.control_points).max() < 1e-11 * np.abs(s.control_points).max()

    @pytest.mark.parametrize("name", SOLIDS)
    def test_sequence_equals_dense_kronecker_solve(self, name):
        s = SOLIDS[name]()
        fit = Fit.for_solid(s)
        rng = np.random.default_rng(1)
        samples = s.evaluate(fit.sample_parameters) + rng.normal(size=(fit.n_samples, 3))
        if s.topology == "cylinder":  # samples on the axis coincide, one per w
            grid = samples.reshape(*s.shape, 3)
            grid[0] = grid[0, :1]
            samples = grid.reshape(-1, 3)
        big = np.kron(np.kron(fit.collocation[0], fit.collocation[1]), fit.collocation[2])
        dense = np.linalg.solve(big, samples).reshape(*s.shape, 3)
        for method in ("partitioned", "kronecker"):
            assert np.abs(fit.refit(samples, method=method) - dense).max() < 1e-9 * np.abs(dense).max()

    def test_steps_follow_the_method(self):
        fit = Fit(default_bases((4, 12, 10), 3, "cylinder"), "cylinder")
        assert fit.steps == ["cap rings", "axis", "outer shell", "inner caps", "interior"]

    @pytest.mark.parametrize("which", ["default cylinder", "non-uniform box"])
    def test_samples_sit_at_basis_maxima(self, which):
        # each sample parameter is where its own basis function peaks: found here by scipy's basis_element, a
        # dense grid and a bounded search (tests/oracles.py), not from the fit's or the basis's own tables
        if which == "default cylinder":
            fit = Fit(default_bases((4, 12, 10), 3, "cylinder"), "cylinder")
        else:
            fit = Fit.for_solid(random_solid(np.random.default_rng(5), shape=(6, 5, 7), degree=(3, 2, 3)))
        for b, x in zip(fit.bases, fit.sample_grid, strict=True):
            assert x.shape == (b.n,)
            for j, xj in enumerate(x):
                best, fbest, f = basis_maximum(b.knots, b.degree, b.periodic, j)
                gap = abs(xj - best)
                assert min(gap, 1.0 - gap if b.periodic else gap) < 1e-6, (b.axis, j, xj, best)
                assert float(f(xj)) >= fbest - 1e-12, (b.axis, j)

    def test_refit_reuses_the_factorisation(self, monkeypatch):
        s = _perturbed(SOLIDS["cylinder"](), np.random.default_rng(2))
        fit = Fit.for_solid(s)

        def refuse(*a, **k):
            raise AssertionError("refit factorised again")
        monkeypatch.setattr(scipy.linalg, "lu_factor", refuse)
        moved = s.evaluate(fit.sample_parameters) + 0.5
        for method in ("partitioned", "kronecker"):
            assert np.abs(fit.solid(moved, method=method).control_points - (s.control_points + 0.5)).max() < 1e-10

    def test_cylinder_axis_stays_collapsed(self):
        s = SOLIDS["cylinder"]()
        fit = Fit.for_solid(s)
        rng = np.random.default_rng(3)
        samples = s.evaluate(fit.sample_parameters).reshape(*s.shape, 3)
        samples[1:] += rng.normal(size=samples[1:].shape)
        for method in ("partitioned", "kronecker"):
            cp = fit.refit(samples, method=method)
            assert np.abs(cp[0] - cp[0, :1]).max() == 0.0

    def test_bad_samples(self):
        fit = Fit.for_solid(SOLIDS["box"]())
        with pytest.raises(ms.ShapeError, match=r"^sample points\b") as info:
            fit.refit(np.zeros((7, 3)))
        assert info.value.code == "SHAPE_INVALID"


class TestAxisSamples:
    """A cylinder's n_v axis samples of one w index are one point (spec #refit): moving any copy with
    ``move_samples`` moves them all, and the refit passes through it; a lone copy moved is refused."""

    def _setup(self):
        s = _perturbed(SOLIDS["cylinder"](), np.random.default_rng(7))
        fit = Fit.for_solid(s)
        return s, fit, s.evaluate(fit.sample_parameters)

    @pytest.mark.parametrize("j", [0, 5, 11])
    def test_moving_any_copy_moves_the_axis(self, j):
        s, fit, samples = self._setup()
        nv, k = s.shape[1], 4
        index = np.ravel_multi_index((0, j, k), s.shape)
        target = samples[index] + [2.0, -1.0, 0.5]
        moved = fit.move_samples(samples, [index], [target])
        copies = fit.coincident(index)
        assert sorted(copies) == sorted(np.ravel_multi_index((np.zeros(nv, int), np.arange(nv), np.full(nv, k)),
                                                             s.shape))
        solid = fit.solid(moved)
        # the refitted solid passes through every sample, the moved axis point included, at every v
        assert np.abs(solid.evaluate(fit.sample_parameters) - moved).max() < 1e-9
        at = np.array([[0.0, v, fit.sample_grid[2][k]] for v in np.linspace(0, 1, 9)])
        assert np.abs(solid.evaluate(at) - target).max() < 1e-9

    def test_a_lone_copy_moved_is_refused(self):
        s, fit, samples = self._setup()
        moved = samples.copy()
        moved[np.ravel_multi_index((0, 3, 4), s.shape)] += 2.0
        with pytest.raises(ms.ShapeError) as info:
            fit.refit(moved)
        assert info.value.code == "REFIT_AXIS_SPLIT" and "w index 4" in str(info.value)

    def test_refit_adjoint_is_the_transpose(self):
        # <refit(s), g> = <s, refit_adjoint(g)> for samples with coincident axis copies, checked against the
        # dense matrix of the refit built column by column
        s = ms.cylinder(5.0, 20.0, shape=(3, 5, 4), degree=2)
        fit = Fit.for_solid(s)
        rng = np.random.default_rng(8)
        n = fit.n_samples
        cols = []
        for i in range(n):     # the refit of each unit "axis-consistent" basis vector
            e = np.zeros((n, 3))
            e[fit.coincident(i), 0] = 1.0
            cols.append(fit.refit(e)[..., 0].ravel())
        g = rng.normal(size=(*s.shape, 3))
        adj = fit.refit_adjoint(g)
        for i in range(n):
            expect = np.dot(cols[i], g[..., 0].ravel())
            got = adj.reshape(-1, 3)[fit.coincident(i), 0].sum()
            assert got == pytest.approx(expect, rel=1e-10, abs=1e-12)

    def test_certified_refit_refuses_a_fold(self):
        s, fit, samples = self._setup()
        assert fit.solid(samples, certify=True).jacobian_certificate().positive
        i = np.ravel_multi_index((2, 3, 5), s.shape)
        moved = fit.move_samples(samples, [i], [samples[i] + [60.0, 0.0, 0.0]])
        assert fit.solid(moved).jacobian_certificate().status == "folded"   # nothing said without certify
        with pytest.raises(ms.MyosolidError) as info:
            fit.solid(moved, certify=True)
        assert info.value.code == "REFIT_FOLDED"


class TestUntangleSections:
    """Plane sections whose samples fold are untangled in their plane; the surface and the volume stay."""

    @staticmethod
    def _folded():
        s = ms.cylinder(10.0, 50.0, shape=(5, 16, 8), degree=(2, 3, 3))
        fit = Fit.for_solid(s)
        grid = s.evaluate(fit.sample_parameters).reshape(*s.shape, 3)
        # row w = 3: the layer next to the rim pushed out past it over a few v, so radial lines leave and
        # re-enter the surface there (det J < 0 at u = 1), while every sample stays in its plane
        grid[3, 2:5, 3, :2] *= 1.35
        return s, fit, grid.reshape(-1, 3)

    def test_a_folded_section_is_untangled_and_the_surface_kept(self):
        s, fit, samples = self._folded()
        assert fit.solid(samples).jacobian_certificate().status == "folded"
        moved_samples, moved = fit.untangle_sections(samples, [0.0, 0.0, 1.0])
        assert [m["index"] for m in moved] == [3]
        # a solve stops once its points have UNTANGLE_STOP of the margin (0.1); the rows are solved again while a
        # section falls short of half of it, so on the finer grid the row ends between the two
        assert moved[0]["before"] < 0 < 0.05 < moved[0]["after"]
        solid = fit.solid(moved_samples)
        assert solid.jacobian_certificate().status == "positive"
        before, after = samples.reshape(*s.shape, 3), moved_samples.reshape(*s.shape, 3)
        # other rows bit for bit; in the moved row the axis and the rim stay, and nothing leaves the plane
        assert np.array_equal(np.delete(before, 3, axis=2), np.delete(after, 3, axis=2))
        assert np.array_equal(before[[0, -1], :, 3], after[[0, -1], :, 3])
        assert np.array_equal(before[..., 2], after[..., 2])
        # the lateral surface is the rim's alone: its control points, and with them the volume (the
        # divergence theorem over the same boundary), equal those of the unperturbed cylinder's
        assert np.array_equal(solid.control_points[-1], fit.solid(before.reshape(-1, 3)).control_points[-1])
        assert np.abs(solid.control_points[-1] - s.control_points[-1]).max() < 1e-9
        assert solid.volume() == pytest.approx(s.volume(), rel=1e-12)

    def test_sections_that_turn_one_way_are_left_alone(self):
        s = ms.cylinder(10.0, 50.0, shape=(5, 16, 8), degree=(2, 3, 3))
        fit = Fit.for_solid(s)
        samples = s.evaluate(fit.sample_parameters)
        out, moved = fit.untangle_sections(samples, [0.0, 0.0, 1.0])
        assert moved == [] and np.array_equal(out, samples)

    def test_rows_not_in_planes_are_left_alone(self):
        s, fit, samples = self._folded()
        out, moved = fit.untangle_sections(samples, [1.0, 0.0, 0.0])   # the rows are not normal to x
        assert moved == [] and np.array_equal(out, samples)

    def test_a_section_turning_the_other_way_is_left_alone(self):
        # one whole row mirrored (its rim too): no move inside the plane can undo that, so nothing moves
        s, fit, samples = self._folded()
        grid = samples.reshape(*s.shape, 3).copy()
        grid[:, :, 5, 0] *= -1.0
        out, moved = fit.untangle_sections(grid.reshape(-1, 3), [0.0, 0.0, 1.0])
        assert moved == [] and np.array_equal(out, grid.reshape(-1, 3))

    def test_no_sections_between_rows(self):
        s, fit, samples = self._folded()
        out, moved = fit.untangle_sections(samples, [0.0, 0.0, 1.0], between=0)
        assert [m["index"] for m in moved] == [3]

    def test_bad_arguments(self):
        s, fit, samples = self._folded()
        for kw in ({"between": -1}, {"rounds": -1}, {"max_iter": 0}, {"margin": 0.0}, {"margin": np.nan}):
            with pytest.raises(ms.ParameterError):
                fit.untangle_sections(samples, [0.0, 0.0, 1.0], **kw)
        for normal in ([0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [1.0, 2.0]):
            with pytest.raises(ms.ParameterError, match="normal"):
                fit.untangle_sections(samples, normal)
        box = ms.box((3.0, 4.0, 5.0), shape=(4, 4, 4))
        with pytest.raises(ms.ParameterError, match="cylinder"):
            Fit.for_solid(box).untangle_sections(box.evaluate(Fit.for_solid(box).sample_parameters), [0, 0, 1.0])
