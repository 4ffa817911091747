"""Deformation, inversion, nesting and fibre architecture against analytic solids and independent checks."""

import itertools
import json

import numpy as np
import pytest

import myosolid as ms
from myosolid.cli import main


def _lumpy_cylinder(seed=0, scale=0.4, shape=(5, 12, 8)):
    s = ms.cylinder(20.0, 150.0, shape=shape)
    rng = np.random.default_rng(seed)
    cp = s.control_points + rng.normal(scale=scale, size=s.control_points.shape)
    cp[0] = cp[0, :1]
    return s.with_control_points(cp)


class TestPreserveVolume:
    def test_stretch_20_percent_thins_the_muscle(self):
        s = ms.cylinder(20.0, 200.0, shape=(4, 12, 10))
        cp = np.array(s.control_points)
        cp[..., 2] *= 1.2
        out, info = ms.preserve_volume(s, cp, full_output=True)
        assert info.relative_error <= 1e-10 and info.iterations <= 10
        assert abs(out.volume() - s.volume()) <= 1e-10 * s.volume()
        r0 = np.linalg.norm(s.evaluate([[1.0, 0.3, 0.5]])[0, :2])
        r1 = np.linalg.norm(out.evaluate([[1.0, 0.3, 0.5]])[0, :2])
        assert r1 < r0 * 0.97  # a lengthening muscle thins
        assert np.abs(out.control_points[0] - out.control_points[0, :1]).max() == 0.0  # axis still collapsed
        assert out.jacobian_certificate().positive

    def test_random_deformation_is_the_closest_lattice(self):
        s = _lumpy_cylinder(1)
        rng = np.random.default_rng(2)
        cp = s.control_points + rng.normal(scale=1.0, size=s.control_points.shape)
        cp[0] = cp[0, :1]
        out, info = ms.preserve_volume(s, cp, full_output=True)
        assert info.relative_error <= 1e-10 and info.iterations <= 10
        # optimality (KKT): the change is parallel to the (axis-averaged) volume gradient
        g = out.volume_gradient()
        g[0] = g[0].mean(axis=0, keepdims=True)
        d = out.control_points - cp
        lam = np.vdot(d, g) / np.vdot(g, g)
        assert np.abs(d - lam * g).max() < 1e-6 * np.abs(d).max()  # the last step used the previous gradient
        # and no better than scipy's constrained optimiser on the same problem
        from scipy.optimize import minimize
        small = ms.box((10.0, 10.0, 10.0), shape=(3, 3, 3), degree=2)
        target = small.volume()
        c1 = small.control_points + np.random.default_rng(3).normal(scale=0.5, size=small.control_points.shape)
        ours = ms.preserve_volume(small, c1)
        res = minimize(lambda x: 0.5 * np.sum((x - c1.ravel()) ** 2), c1.ravel(), method="SLSQP",
                       jac=lambda x: x - c1.ravel(), constraints=[{
                           "type": "eq",
                           "fun": lambda x: small.with_control_points(x.reshape(c1.shape)).volume() - target,
                           "jac": lambda x: small.with_control_points(x.reshape(c1.shape)).volume_gradient().ravel()}],
                       options={"ftol": 1e-14, "maxiter": 200})
        assert 0.5 * np.sum((ours.control_points - c1) ** 2) <= res.fun * (1 + 1e-6) + 1e-12

    def test_fixed_points_and_target(self):
        s = ms.box((10.0, 10.0, 30.0), shape=(4, 4, 5))
        fixed = np.zeros(s.shape, dtype=bool)
        fixed[:, :, 0] = True  # the origin attachment does not move
        out = ms.preserve_volume(s, target=1.1 * s.volume(), fixed=fixed)
        assert out.volume() == pytest.approx(1.1 * s.volume(), rel=1e-12)
        assert np.array_equal(out.control_points[:, :, 0], s.control_points[:, :, 0])

    def test_errors(self):
        s = ms.cylinder()
        with pytest.raises(ms.ShapeError, match=r"^control points\b") as info:
            ms.preserve_volume(s, np.zeros((2, 2, 2, 3)))
        assert info.value.code == "SHAPE_INVALID"
        bad = np.array(s.control_points)
        bad[0, 1, 0] += 1.0
        with pytest.raises(ms.ShapeError, match=r"u = 0") as info:
            ms.preserve_volume(s, bad)
        assert info.value.code == "SHAPE_INVALID"
        with pytest.raises(ms.MyosolidError) as info:
            ms.preserve_volume(s, fixed=np.ones(s.shape, dtype=bool), target=2.0)
        assert info.value.code == "VOLUME_NOT_ADJUSTABLE"


def _network(stiffness=50.0, damping=0.5, mass=1.0):
    s = ms.cylinder(10.0, 60.0, shape=(4, 8, 6))
    fit = ms.Fit.for_solid(s)
    return s, fit, ms.ViscoelasticNetwork(fit, s.evaluate(fit.sample_parameters), stiffness=stiffness,
                                          damping=damping, mass=mass)


class TestViscoelasticNetwork:
    def test_rest_state_is_an_equilibrium(self):
        s, fit, net = _network()
        x0 = net.x.copy()
        for _ in range(5):
            net.step(0.01)
        assert np.abs(net.x - x0).max() < 1e-12
        assert np.abs(net.solid().control_points - s.control_points).max() < 1e-9

    def test_energy_never_increases_with_damping(self):
        s, fit, net = _network()
        rng = np.random.default_rng(0)
        net.x = net.x + rng.normal(scale=0.5, size=net.x.shape)
        e = [net.energy()]
        for _ in range(60):
            net.step(0.02)
            e.append(net.energy())
        assert all(b <= a * (1 + 1e-12) for a, b in itertools.pairwise(e))
        assert e[-1] < 0.5 * e[0]

    def test_stiff_network_is_stable_where_explicit_blows_up(self):
        s, fit, net = _network(stiffness=1e5, damping=1.0)
        rng = np.random.default_rng(1)
        kick = rng.normal(scale=0.1, size=net.x.shape)
        explicit = _network(stiffness=1e5, damping=1.0)[2]
        net.x = net.x + kick
        explicit.x = explicit.x + kick
        dt = 0.01  # far above 2 / sqrt(k / m) ~ 0.006 for one unit
        for _ in range(40):
            net.step(dt)
            explicit.step_explicit(dt)
        assert np.isfinite(net.energy()) and net.energy() < 1e3
        assert not np.isfinite(explicit.energy()) or explicit.energy() > 1e6

    def test_pulled_solid_converges_to_the_static_solution(self):
        s, fit, net = _network(stiffness=20.0, damping=2.0)
        origin = fit.sample_parameters[:, 2] == 0.0
        net.fix(origin)
        insertion_nodes = np.unique(net.node_of_sample(np.flatnonzero(fit.sample_parameters[:, 2] == 1.0)))
        net.external[insertion_nodes, 2] = 1.0
        rest = net.x.copy()
        for _ in range(600):
            net.step(0.05)
        # the static solution, found independently: forces vanish at the free nodes (scipy root finding)
        from scipy.optimize import least_squares
        free = ~net.fixed

        def residual(y):
            x = rest.copy()
            x[free] = y.reshape(-1, 3)
            return net.forces(x, np.zeros_like(x))[free].ravel()
        static = least_squares(residual, net.x[free].ravel() * 0.0 + rest[free].ravel(), xtol=1e-14, ftol=1e-14,
                               gtol=1e-14).x.reshape(-1, 3)
        assert np.abs(net.x[free] - static).max() < 1e-5
        assert np.abs(net.v).max() < 1e-6
        stretched = net.solid()
        assert stretched.evaluate([[0.5, 0.0, 1.0]])[0, 2] > s.evaluate([[0.5, 0.0, 1.0]])[0, 2]

    def test_volume_constraint_per_step(self):
        s, fit, net = _network(stiffness=20.0, damping=2.0)
        net.fix(fit.sample_parameters[:, 2] == 0.0)
        net.external[np.unique(net.node_of_sample(np.flatnonzero(fit.sample_parameters[:, 2] == 1.0))), 2] = 2.0
        v0 = s.volume()
        vols = []
        net.run(0.05, 10, keep_volume=v0, callback=lambda n, nw, sol: vols.append(sol.volume()))
        assert np.allclose(vols, v0, rtol=1e-10)


    def test_step_solves_backward_euler(self):
        """Converged projective dynamics is the backward-Euler step: its residual, written with the direct
        Kelvin-Voigt forces (``forces``, no projection), vanishes."""
        s, fit, net = _network(stiffness=80.0, damping=0.7, mass=0.5)
        net.fix(fit.sample_parameters[:, 2] == 0.0)
        rng = np.random.default_rng(3)
        net.x = net.x + rng.normal(scale=0.3, size=net.x.shape) * ~net.fixed[:, None]
        net.v = rng.normal(scale=2.0, size=net.x.shape) * ~net.fixed[:, None]
        net.external[:] = rng.normal(scale=0.5, size=net.x.shape)
        x0, v0, dt = net.x.copy(), net.v.copy(), 0.02
        net.step(dt, iterations=400)
        free = ~net.fixed
        r = net.mass[:, None] * (net.x - x0 - dt * v0) / dt ** 2 - net.forces(net.x, (net.x - x0) / dt)
        scale = np.abs(net.mass[:, None] * (net.x - x0) / dt ** 2).max()
        assert np.abs(r[free]).max() < 1e-9 * scale
        # fewer iterations approach it steadily (the local/global iteration converges)
        errors = []
        for its in (1, 3, 10):
            other = _network(stiffness=80.0, damping=0.7, mass=0.5)[2]
            other.fix(fit.sample_parameters[:, 2] == 0.0)
            other.x, other.v, other.external[:] = x0.copy(), v0.copy(), net.external
            other.step(dt, iterations=its)
            errors.append(np.abs(other.x - net.x).max())
        assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-2 * np.abs(net.x - x0).max()

    def test_factorised_once_per_dt_material_and_fixed_set(self):
        s, fit, net = _network()
        origin = fit.sample_parameters[:, 2] == 0.0
        insertion = fit.sample_parameters[:, 2] == 1.0
        net.fix(origin)
        start = s.evaluate(fit.sample_parameters)[insertion]
        for n in range(20):   # a driven insertion: new positions every step, the same fixed set
            net.fix(insertion, start + [0.0, 0.0, 0.1 * (n + 1)])
            net.step(0.01)
        assert net.factorisations == 1
        net.step(0.02)
        assert net.factorisations == 2
        net.stiffness[0] *= 2.0    # per-unit material
        net.step(0.02)
        assert net.factorisations == 3
        # the driven samples went where they were put, and stayed there
        assert np.abs(net.sample_points()[insertion] - (start + [0.0, 0.0, 2.0])).max() == 0.0
        net.release(insertion)
        net.step(0.02)
        assert net.factorisations == 4

    def test_fixed_samples_never_move_while_volume_is_kept(self):
        s, fit, net = _network(stiffness=20.0, damping=2.0)
        origin = fit.sample_parameters[:, 2] == 0.0
        insertion = fit.sample_parameters[:, 2] == 1.0
        net.fix(origin)
        held = net.sample_points()[origin].copy()
        start = s.evaluate(fit.sample_parameters)[insertion]
        v0 = s.volume()
        errors = []
        for n in range(40):
            net.fix(insertion, start + [0.0, 0.0, 0.25 * min(n + 1, 20)])
            net.step(0.02)
            info = net.project_volume(v0)
            solid = net.solid()
            # measured by the other quadrature (det J over the volume), not the rule the projection used
            errors.append(abs(solid.signed_volume(method="jacobian") - v0) / v0)
            assert info.relative_error <= 1e-12
            assert np.array_equal(net.sample_points()[origin], held)
            assert np.array_equal(net.sample_points()[insertion], start + [0.0, 0.0, 0.25 * min(n + 1, 20)])
        assert max(errors) <= 1e-9
        # the length went up by 5 mm with the volume kept: the muscle got thinner in the middle
        mid = [[1.0, v, 0.5] for v in np.linspace(0, 1, 8, endpoint=False)]
        assert np.linalg.norm(solid.evaluate(mid)[:, :2], axis=1).mean() < np.linalg.norm(
            s.evaluate(mid)[:, :2], axis=1).mean()

    def test_run_keeps_volume_without_moving_attachments(self):
        s, fit, net = _network(stiffness=20.0, damping=2.0)
        origin = fit.sample_parameters[:, 2] == 0.0
        net.fix(origin)
        held = net.sample_points()[origin].copy()
        net.external[np.unique(net.node_of_sample(np.flatnonzero(fit.sample_parameters[:, 2] == 1.0))), 2] = 2.0
        v0 = s.volume()
        vols, msgs = [], []
        net.run(0.05, 10, keep_volume=v0, callback=lambda n, nw, sol: vols.append(sol.volume()),
                progress=msgs.append)
        assert np.allclose(vols, v0, rtol=1e-10)
        assert np.array_equal(net.sample_points()[origin], held)
        assert msgs and msgs[-1].startswith("network step 10/10")

    def test_bad_arguments(self):
        s, fit, net = _network()
        for bad in (0.0, -1.0, float("nan")):
            with pytest.raises(ms.ParameterError):
                net.step(bad)
        with pytest.raises(ms.ParameterError):
            net.step(0.01, iterations=0)
        with pytest.raises(ms.ShapeError):
            net.fix(np.ones(3, dtype=bool))
        net.fix(np.ones(fit.n_samples, dtype=bool))
        with pytest.raises(ms.ParameterError):
            net.step(0.01)


class TestInversion:
    def test_recovers_points_inside(self):
        s = _lumpy_cylinder(3)
        rng = np.random.default_rng(4)
        p = rng.random((3000, 3))
        p[:30, 0] = 0.0   # on the axis
        p[30:60, 1] = 0.0  # on the seam
        x = s.evaluate(p)
        q, ok = s.invert(x)
        assert ok.all()
        assert np.abs(s.evaluate(q) - x).max() < 1e-9

    def test_points_outside_are_flagged(self):
        s = _lumpy_cylinder(5)
        x = s.evaluate(np.random.default_rng(6).random((100, 3))) + [0.0, 0.0, 500.0]
        _, ok = s.invert(x)
        assert not ok.any()

    def test_box_matches_the_identity(self):
        s = ms.box((2.0, 3.0, 4.0), shape=(4, 4, 4))
        p = np.random.default_rng(7).random((200, 3))
        q, ok = s.invert(p * [2.0, 3.0, 4.0])
        assert ok.all() and np.abs(q - p).max() < 1e-9


class TestNesting:
    def _pair(self):
        parent = _lumpy_cylinder(8, scale=0.2)
        child = ms.cylinder(8.0, 80.0, shape=(4, 8, 5)).transformed(offset=(0.0, 0.0, 30.0))
        return parent, child

    def test_child_follows_the_parent(self):
        parent, child = self._pair()
        for stores in ("control_points", "sample_points"):
            link = ms.embed(child, parent, stores=stores, child_id="inner", parent_id="whole")
            same = ms.nested_solid(link, parent, child)
            assert np.abs(same.control_points - child.control_points).max() < 1e-8
            a = np.diag([1.3, 0.8, 1.1])
            moved_parent = parent.transformed(a, (1.0, 2.0, 3.0))
            moved_child = ms.nested_solid(link, moved_parent, child)
            # an affine parent map carries the child exactly
            assert np.abs(moved_child.control_points - (child.control_points @ a.T + [1, 2, 3])).max() < 1e-8

    def test_chains_and_documents(self, tmp_path):
        parent, child = self._pair()
        grandchild = ms.cylinder(3.0, 30.0, shape=(3, 8, 4), degree=(2, 3, 3)).transformed(offset=(0, 0, 50.0))
        l1 = ms.embed(child, parent, child_id="inner", parent_id="whole")
        l2 = ms.embed(grandchild, child, child_id="core", parent_id="inner")
        m = ms.Muscle(solids={i: ms.SolidRecord(i, s, fibre_group="whole") for i, s in
                              (("whole", parent), ("inner", child), ("core", grandchild))},
                      nesting=[l1, l2], muscle={"name": "nest"}, frame={"description": "test"})
        path = ms.save(m, tmp_path / "n.myosolid.json")
        loaded = ms.load(path)
        bent = loaded["whole"].transformed(np.diag([1.0, 1.0, 1.5]))
        out = ms.update_nested(loaded, {"whole": bent})
        assert set(out) == {"whole", "inner", "core"}
        assert np.abs(out["core"].control_points[..., 2] - 1.5 * grandchild.control_points[..., 2]).max() < 1e-7

    def test_solids_linked_at_common_points(self):
        # two blocks sharing the face x = 10: moving the first drags the shared samples of the second
        a = ms.box((10.0, 10.0, 20.0), shape=(4, 4, 4))
        b = ms.box((10.0, 10.0, 20.0), origin=(10.0, 0.0, 0.0), shape=(4, 4, 4))
        fa, fb = ms.Fit.for_solid(a), ms.Fit.for_solid(b)
        sa, sb = a.evaluate(fa.sample_parameters), b.evaluate(fb.sample_parameters)
        link = ms.link_common_points(sa, sb)
        assert len(link.pairs) == 16  # the 4 x 4 samples of the shared face
        moved_a = sa + [0.0, 0.0, 5.0] * (sa[:, 2:3] / 20.0)  # stretch a along z
        new_b = fb.solid(link.carry(moved_a, sb))
        face = np.stack(np.meshgrid([0.0], np.linspace(0, 1, 7), np.linspace(0, 1, 9), indexing="ij"),
                        -1).reshape(-1, 3)
        other = face.copy()
        other[:, 0] = 1.0
        assert np.abs(new_b.evaluate(face) - fa.solid(moved_a).evaluate(other)).max() < 1e-9
        with pytest.raises(ms.MyosolidError) as info:
            ms.link_common_points(sa, sb + 100.0)
        assert info.value.code == "NO_COMMON_POINTS"

    def test_kept_nesting_equals_a_fresh_refit_on_the_catalogue(self):
        """Every compartment of the VHM soleus after a parent move, through the kept tables and fits, equals
        the child refitted from scratch (a new Fit, the parent evaluated point by point) to 1e-9 mm."""
        from pathlib import Path
        m = ms.load(Path(__file__).parents[1] / "muscles/vhm-right-soleus/vhm-right-soleus.myosolid.json")
        whole = m.solids["whole"].solid
        rng = np.random.default_rng(5)
        d = rng.normal(scale=0.3, size=whole.control_points.shape)
        d[0] = d[0, :1]
        moved = whole.with_control_points(whole.control_points + d)
        nest = ms.Nesting(m)
        out = nest.update({"whole": moved})
        assert set(out) == set(m.solids)
        for link in m.nesting:
            child = m.solids[link.child].solid
            fresh = ms.Fit(child.bases, child.topology).solid(moved.evaluate(link.parameters.reshape(-1, 3)),
                                                                 method="partitioned")
            assert np.abs(out[link.child].control_points - fresh.control_points).max() < 1e-9, link.child
        # the fits are factorised once and kept with the rest children
        fits = {k: m.solids[k].solid.derived["fit"] for k in out if k != "whole"}
        nest.update({"whole": moved})
        ms.nested_solid(m.nesting[0], moved, m.solids[m.nesting[0].child].solid)
        assert all(m.solids[k].solid.derived["fit"] is f for k, f in fits.items())

    def test_kept_nesting_when_the_parent_axis_is_not_one_point_bit_for_bit(self):
        """The septum's folded refit applies while the parent's axis copies are identical; copies apart by
        rounding (within the collapse tolerance) take the evaluate-and-refit path: the same result."""
        from pathlib import Path
        m = ms.load(Path(__file__).parents[1] / "muscles/vhm-right-soleus/vhm-right-soleus.myosolid.json")
        whole = m.solids["whole"].solid
        cp = np.array(whole.control_points)
        cp[0] += np.random.default_rng(6).normal(scale=1e-12, size=cp[0].shape)
        moved = ms.BSplineSolid.from_bases(whole.bases, cp, whole.topology)
        out = ms.Nesting(m).update({"whole": moved})
        link = next(li for li in m.nesting if li.child == "septum")
        child = m.solids["septum"].solid
        fresh = ms.Fit(child.bases, child.topology).solid(moved.evaluate(link.parameters.reshape(-1, 3)))
        assert np.abs(out["septum"].control_points - fresh.control_points).max() < 1e-9

    def test_common_points_in_the_same_update(self):
        a = ms.box((10.0, 10.0, 20.0), shape=(4, 4, 4))
        b = ms.box((10.0, 10.0, 20.0), origin=(10.0, 0.0, 0.0), shape=(4, 4, 4))
        inner = ms.box((4.0, 4.0, 8.0), origin=(13.0, 3.0, 6.0), shape=(3, 3, 3), degree=2)
        link = ms.embed(inner, b, stores="sample_points", child_id="inner", parent_id="b")
        m = ms.Muscle(solids={i: ms.SolidRecord(i, s, fibre_group="whole") for i, s in
                              (("a", a), ("b", b), ("inner", inner))},
                      nesting=[link], muscle={"name": "pair"}, frame={"description": "test"})
        fa, fb = ms.Fit.for_solid(a), ms.Fit.for_solid(b)
        sa, sb = a.evaluate(fa.sample_parameters), b.evaluate(fb.sample_parameters)
        common = ms.link_common_points(sa, sb)
        nest = ms.Nesting(m, common=[("a", "b", common)])
        moved_a = fa.solid(sa + [0.0, 0.0, 5.0] * (sa[:, 2:3] / 20.0))
        out = nest.update({"a": moved_a})
        assert set(out) == {"a", "b", "inner"}
        expect_b = fb.solid(common.carry(moved_a.evaluate(fa.sample_parameters), sb))
        assert np.abs(out["b"].control_points - expect_b.control_points).max() < 1e-12
        expect_inner = ms.nested_solid(link, expect_b, inner)
        assert np.abs(out["inner"].control_points - expect_inner.control_points).max() < 1e-9

    def test_outside_child_is_refused(self):
        parent, child = self._pair()
        with pytest.raises(ms.MyosolidError) as info:
            ms.embed(child.transformed(offset=(0, 0, 400.0)), parent)
        assert info.value.code == "NESTING_OUTSIDE"


class TestArchitecture:
    def test_straight_cylinder(self):
        a = ms.architecture(ms.cylinder(10.0, 80.0, shape=(4, 12, 6)), n_fibres=1000)
        assert a["fibres"] == 1000
        assert a["fibre_length_mm"]["mean"] == pytest.approx(80.0, abs=1e-9)
        assert a["fibre_length_mm"]["sd"] < 1e-9
        assert a["pennation_line_of_action_deg"]["mean"] < 1e-6
        assert a["attachment_angle_deg"]["origin"]["mean"] == pytest.approx(90.0, abs=1e-6)
        v = a["volume_mm3"]
        assert a["pcsa_mm2"]["volume_over_length"] == pytest.approx(v / 80.0)

    def test_sheared_box(self):
        alpha = np.radians(30.0)
        b = ms.box((20.0, 20.0, 50.0), shape=(3, 3, 3), degree=2)
        cp = np.array(b.control_points)
        cp[..., 0] += np.tan(alpha) * cp[..., 2]
        a = ms.architecture(b.with_control_points(cp), n_fibres=1000)
        assert a["fibre_length_mm"]["mean"] == pytest.approx(50.0 / np.cos(alpha), rel=1e-12)
        assert a["attachment_angle_deg"]["origin"]["mean"] == pytest.approx(60.0, abs=1e-9)
        assert a["attachment_angle_deg"]["insertion"]["mean"] == pytest.approx(60.0, abs=1e-9)
        assert a["pennation_line_of_action_deg"]["mean"] < 1e-6  # standalone: its own line of action is sheared too

    @staticmethod
    def _pennate_muscle(angles):
        """A 40 x 40 x 100 mm box muscle (line of action +z) with one nested 10 x 10 x 30 mm box per angle, its
        fibres (w) sheared by that angle in x: every fibre is at exactly |angle| to the line of action."""
        parent = ms.box((40.0, 40.0, 100.0), shape=(2, 2, 2), degree=1)
        solids = {"whole": ms.SolidRecord("whole", parent, fibre_group="whole")}
        links = []
        for n, ang in enumerate(angles):
            child = ms.box((10.0, 10.0, 30.0), origin=(13.0, 5.0 + 15.0 * n, 10.0), shape=(2, 2, 2), degree=1)
            cp = np.array(child.control_points)
            cp[..., 0] += np.tan(np.radians(ang)) * (cp[..., 2] - 10.0)
            sid = f"c{n}"
            solids[sid] = ms.SolidRecord(sid, child.with_control_points(cp), fibre_group="posterior")
            links.append(ms.NestingLink(sid, "whole", "control_points", cp / [40.0, 40.0, 100.0]))
        return ms.Muscle(solids=solids, muscle={"name": "x"}, frame={"description": "test"}, nesting=links)

    def test_uniformly_pennate_box_at_25_degrees(self):
        a = ms.architecture(self._pennate_muscle([25.0]), n_fibres=1000)["solids"]["c0"]
        cos = np.cos(np.radians(25.0))
        assert a["pennation_line_of_action_deg"]["mean"] == pytest.approx(25.0, abs=1e-9)
        assert a["pennation_line_of_action_deg"]["sd"] < 1e-9
        assert a["fibre_length_mm"]["mean"] == pytest.approx(30.0 / cos, rel=1e-12)
        assert a["volume_mm3"] == pytest.approx(3000.0, rel=1e-12)              # a shear keeps volume
        assert a["pcsa_mm2"]["with_pennation"] == pytest.approx(3000.0 * cos / (30.0 / cos), rel=1e-9)
        assert a["line_of_action_of"] == "whole"

    def test_bipennate_wedge(self):
        arch = ms.architecture(self._pennate_muscle([25.0, -25.0]), n_fibres=1000)
        for sid in ("c0", "c1"):
            assert arch["solids"][sid]["pennation_line_of_action_deg"]["mean"] == pytest.approx(25.0, abs=1e-9)
        g = arch["groups"]["posterior"]
        assert g["pennation_line_of_action_deg"]["mean"] == pytest.approx(25.0, abs=1e-9)
        assert g["pcsa_mm2"]["with_pennation"] > 0

    def test_reversed_fibres_still_pennate_in_0_90(self):
        m = self._pennate_muscle([25.0])
        s = m["c0"]
        cp = np.array(s.control_points)[::-1, :, ::-1]     # fibres insertion to origin, still right-handed
        m.solids["c0"] = ms.SolidRecord("c0", s.with_control_points(cp), fibre_group="posterior")
        a = ms.architecture(m, n_fibres=200)["solids"]["c0"]
        assert a["pennation_line_of_action_deg"]["mean"] == pytest.approx(25.0, abs=1e-9)
        assert a["pcsa_mm2"]["with_pennation"] > 0

    def test_twisted_box(self):
        # top face turned by phi about z: the fibre from bottom point p (x, y) ends at R p, 40 mm up
        phi = np.radians(30.0)
        b = ms.box((20.0, 20.0, 40.0), origin=(-10.0, -10.0, 0.0), shape=(2, 2, 2), degree=1)
        cp = np.array(b.control_points)
        c, s_ = np.cos(phi), np.sin(phi)
        x, y = cp[:, :, 1, 0].copy(), cp[:, :, 1, 1].copy()
        cp[:, :, 1, 0], cp[:, :, 1, 1] = c * x - s_ * y, s_ * x + c * y
        a = ms.architecture(b.with_control_points(cp), n_fibres=4000)
        g = (np.arange(400) + 0.5) / 400 * 20.0 - 10.0     # midpoint rule over the bottom square
        r = np.hypot(*np.meshgrid(g, g))
        off = 2.0 * r * np.sin(phi / 2.0)
        assert a["pennation_line_of_action_deg"]["mean"] == pytest.approx(np.degrees(np.arctan2(off, 40.0)).mean(),
                                                                           abs=0.3)
        assert a["fibre_length_mm"]["mean"] == pytest.approx(np.hypot(off, 40.0).mean(), abs=0.1)

    def test_fibre_length_by_streamline_integration(self):
        """RK4 through the fibre direction field (inversion at every stage) against the exact curve length."""
        from scipy.integrate import quad
        b = ms.box((20.0, 20.0, 60.0), shape=(2, 2, 3), degree=(1, 1, 2))
        cp = np.array(b.control_points)
        cp[:, :, 1, 0] += 12.0                            # a bow: every fibre is a parabola
        s = b.with_control_points(cp)
        arch = ms.architecture(s, n_fibres=50)
        seeds = ms.seed_fibres(s, 50, seed=0)             # the seeds architecture used (one solid, seed 0)
        exact = [quad(lambda w, uv=uv: np.linalg.norm(s.jacobian([[uv[0], uv[1], w]])[0, :, 2]), 0.0, 1.0,
                      epsabs=1e-11)[0] for uv in seeds]
        assert arch["fibre_length_mm"]["mean"] == pytest.approx(np.mean(exact), rel=1e-9)

        def field(p):
            return ms.fibre_direction(s, p[None])[0][0]

        h = 0.5
        for uv, want in zip(seeds[:3], exact[:3], strict=True):
            p = s.evaluate([[uv[0], uv[1], 0.0]])[0]
            length = 0.0
            while True:
                k1 = field(p)
                k2 = field(p + 0.5 * h * k1)
                k3 = field(p + 0.5 * h * k2)
                k4 = field(p + h * k3)
                q = p + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
                if q[2] >= 60.0:                          # the insertion face is z = 60
                    length += h * (60.0 - p[2]) / (q[2] - p[2])
                    break
                p, length = q, length + h
            assert length == pytest.approx(want, abs=2e-3)

    def test_straight_cylinder_pcsa(self):
        a = ms.architecture(ms.cylinder(10.0, 80.0, shape=(4, 12, 6)), n_fibres=500)
        assert a["pcsa_mm2"]["with_pennation"] == pytest.approx(a["volume_mm3"] / 80.0, rel=1e-9)

    def test_fibre_direction_field(self):
        s = _lumpy_cylinder(9)
        p = np.random.default_rng(10).random((50, 3))
        d, ok = ms.fibre_direction(s, s.evaluate(p))
        ref = s.jacobian(p)[:, :, 2]
        assert ok.all() and np.abs(d - ref / np.linalg.norm(ref, axis=1, keepdims=True)).max() < 1e-7

    def test_seeds_are_uniform_by_area(self):
        s = ms.cylinder(10.0, 50.0)
        uv = ms.seed_fibres(s, 20000, seed=1)
        r = np.linalg.norm(s.evaluate(np.column_stack([uv, np.zeros(len(uv))]))[:, :2], axis=1)
        # uniform on a disc: P(r < R/2) = 1/4
        assert abs(np.mean(r < 5.0 * np.max(r) / np.max(r)) - 0.25) < 0.02

    def test_cli(self, tmp_path, capsys):
        m = ms.Muscle(solids={"a": ms.SolidRecord("a", ms.cylinder(10.0, 80.0), fibre_group="posterior")},
                      muscle={"name": "x"}, frame={"description": "test"})
        p = ms.save(m, tmp_path / "a.myosolid.json")
        assert main(["architecture", str(p), "--json", "--fibres", "1000"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["groups"]["posterior"]["fibre_length_mm"]["mean"] == pytest.approx(80.0)
        assert main(["architecture", str(p), "--fibres", "1000"]) == 0
        assert "| posterior | 25.1 | 80.0 +/- 0.0 | 0.0 |" in capsys.readouterr().out
