"""The B-spline solid against scipy NdBSpline, the textbook recursion, finite differences and analytic shapes."""

import numpy as np
import pytest
from oracles import naive_basis_row, oracle_signed_volume, random_solid, to_scipy

import myosolid as ms


def _naive_point(solid, x):
    rows = [naive_basis_row(b.knots, b.degree, b.periodic, xi) for b, xi in zip(solid.bases, x, strict=True)]
    return np.einsum("i,j,k,ijkd->d", *rows, solid.control_points)


CASES = [
    dict(shape=(5, 6, 7), degree=(3, 2, 3), periodic=(False, False, False)),
    dict(shape=(4, 4, 4), degree=(1, 1, 1), periodic=(False, False, False)),
    dict(shape=(6, 7, 6), degree=(5, 3, 2), periodic=(False, False, False)),
    dict(shape=(5, 6, 7), degree=(3, 2, 3), periodic=(False, False, False), clamped=False),
    dict(shape=(5, 9, 6), degree=(2, 3, 3), periodic=(False, True, False)),
]


class TestEvaluation:
    @pytest.mark.parametrize("case", CASES)
    def test_matches_scipy_ndbspline(self, case):
        rng = np.random.default_rng(0)
        solid = random_solid(rng, **case)
        x = rng.random((2000, 3))
        x[:5] = [[0, 0, 0], [1, 1, 1], [0, 1, 0], [1, 0, 0.5], [0.5, 0.999999, 1]]
        ref = to_scipy(solid)(x)
        assert np.abs(solid.evaluate(x) - ref).max() < 1e-12 * np.abs(ref).max()

    @pytest.mark.parametrize("case", CASES)
    def test_matches_textbook_recursion(self, case):
        rng = np.random.default_rng(1)
        solid = random_solid(rng, **case)
        x = rng.random((20, 3))
        ref = np.array([_naive_point(solid, xi) for xi in x])
        assert np.abs(solid.evaluate(x) - ref).max() < 1e-12 * np.abs(ref).max()

    @pytest.mark.parametrize("case", CASES)
    def test_grid_matches_scattered(self, case):
        rng = np.random.default_rng(2)
        solid = random_solid(rng, **case)
        u, v, w = rng.random(7), rng.random(8), rng.random(9)
        g = solid.evaluate_grid(u, v, w)
        pts = np.stack(np.meshgrid(u, v, w, indexing="ij"), -1)
        assert g.shape == (7, 8, 9, 3)
        assert np.abs(g - solid.evaluate(pts)).max() < 1e-12 * np.abs(g).max()

    @pytest.mark.parametrize("case", CASES)
    def test_jacobian_matches_scipy_and_finite_differences(self, case):
        rng = np.random.default_rng(3)
        solid = random_solid(rng, **case)
        x = 0.05 + 0.9 * rng.random((300, 3))
        J = solid.jacobian(x)
        spl = to_scipy(solid)
        for b, nu in enumerate([(1, 0, 0), (0, 1, 0), (0, 0, 1)]):
            ref = spl(x, nu=nu)
            assert np.abs(J[:, :, b] - ref).max() < 1e-10 * np.abs(ref).max()
        h = 1e-6
        for b in range(3):
            e = np.zeros(3)
            e[b] = h
            fd = (solid.evaluate(x + e) - solid.evaluate(x - e)) / (2 * h)
            assert np.abs(J[:, :, b] - fd).max() < 1e-5 * np.abs(fd).max()
        grid = solid.jacobian_grid(x[:4, 0], x[:5, 1], x[:6, 2])
        pts = np.stack(np.meshgrid(x[:4, 0], x[:5, 1], x[:6, 2], indexing="ij"), -1)
        assert np.abs(grid - solid.jacobian(pts)).max() < 1e-10 * np.abs(grid).max()

    def test_second_derivatives_match_scipy(self):
        rng = np.random.default_rng(4)
        solid = random_solid(rng, **CASES[0])
        x = rng.random((100, 3))
        orders = [[2, 0, 0], [1, 1, 0], [0, 1, 1], [1, 0, 1], [0, 0, 2]]
        d = solid.derivatives(x, orders)
        spl = to_scipy(solid)
        for m, nu in enumerate(orders):
            ref = spl(x, nu=tuple(nu))
            assert np.abs(d[:, m] - ref).max() < 1e-9 * np.abs(ref).max()

    def test_batch_shapes(self):
        s = ms.box(shape=(3, 3, 3), degree=2)
        x = np.full((2, 5, 3), 0.25)
        assert s.evaluate(x).shape == (2, 5, 3)
        assert s.jacobian(x).shape == (2, 5, 3, 3)

    def test_partition_of_unity_reproduces_translation(self):
        rng = np.random.default_rng(5)
        solid = random_solid(rng, **CASES[4])
        shifted = solid.with_control_points(solid.control_points + [1.5, -2.0, 3.0])
        x = rng.random((500, 3))
        assert np.abs(shifted.evaluate(x) - solid.evaluate(x) - [1.5, -2.0, 3.0]).max() < 1e-12

    def test_affine_invariance(self):
        rng = np.random.default_rng(6)
        solid = random_solid(rng, **CASES[4])
        a = rng.normal(size=(3, 3))
        b = rng.normal(size=3)
        x = rng.random((500, 3))
        t = solid.transformed(a, b)
        assert np.abs(t.evaluate(x) - (solid.evaluate(x) @ a.T + b)).max() < 1e-11
        assert np.abs(t.jacobian(x) - a @ solid.jacobian(x)).max() < 1e-10

    def test_periodic_seam(self):
        s = ms.cylinder(3.0, 10.0, shape=(4, 9, 5))
        u = np.full(50, 0.7)
        w = np.linspace(0, 1, 50)
        eps = 1e-10
        a = s.evaluate(np.stack([u, np.full(50, 1 - eps), w], -1))
        b = s.evaluate(np.stack([u, np.full(50, eps), w], -1))
        c = s.evaluate(np.stack([u, np.zeros(50), w], -1))
        d = s.evaluate(np.stack([u, np.ones(50), w], -1))
        assert np.abs(a - b).max() < 1e-8 and np.array_equal(c, d)
        ja = s.jacobian(np.stack([u, np.full(50, 1 - eps), w], -1))
        jb = s.jacobian(np.stack([u, np.full(50, eps), w], -1))
        assert np.abs(ja - jb).max() < 1e-7


class TestVolume:
    def test_identity_box_has_volume_one(self):
        for degree in [(1, 1, 1), (3, 3, 3), (2, 4, 5)]:
            s = ms.box(shape=tuple(d + 2 for d in degree), degree=degree)
            assert abs(s.volume() - 1.0) < 1e-14

    def test_affine_image_has_volume_abs_det(self):
        rng = np.random.default_rng(7)
        s = ms.box(shape=(5, 4, 6), degree=(3, 2, 3))
        for _ in range(5):
            a = rng.normal(size=(3, 3))
            t = s.transformed(a, rng.normal(size=3))
            assert abs(t.volume() - abs(np.linalg.det(a))) < 1e-13 * max(1, abs(np.linalg.det(a)))
            assert np.sign(t.signed_volume()) == np.sign(np.linalg.det(a))

    @pytest.mark.parametrize("case", CASES[:3] + CASES[4:])
    def test_exact_against_dense_quadrature(self, case):
        # det J from the scipy oracle, integrated by numpy's Gauss-Legendre rule on the knot spans found here:
        # neither the engine's Jacobian nor its quadrature tables (BSplineBasis.gauss_table) take part
        rng = np.random.default_rng(8)
        s = random_solid(rng, **case)
        dense = oracle_signed_volume(s)
        assert abs(s.signed_volume() - dense) < 1e-12 * abs(dense)
        assert abs(s.signed_volume(method="jacobian") - dense) < 1e-12 * abs(dense)

    def test_exact_against_divergence_theorem(self):
        # V = 1/3 of the flux of x through the boundary: an independent integral over faces.
        s = ms.cylinder(2.0, 7.0, shape=(4, 10, 6)).refined(1)
        rng = np.random.default_rng(9)
        s = s.with_control_points(s.control_points + rng.normal(scale=0.05, size=s.control_points.shape)
                                  * (np.arange(4) > 0)[:, None, None, None])
        g, gw = np.polynomial.legendre.leggauss(8)
        total = 0.0
        for face in s.boundary_faces():
            surf = s.boundary_surface(face)
            rules = []
            for b in surf.bases:  # Gauss points on every knot span of the face
                br = b.breakpoints
                h = (br[1:] - br[:-1])[:, None]
                rules.append(((br[:-1, None] + 0.5 * h * (g + 1)).ravel(), (0.5 * h * gw).ravel()))
            (x, wx), (y, wy) = rules
            st = np.stack(np.meshgrid(x, y, indexing="ij"), -1).reshape(-1, 2)
            p, ds, dt = surf.evaluate(st), surf.evaluate(st, (1, 0)), surf.evaluate(st, (0, 1))
            flux = np.einsum("nd,nd->n", p, np.cross(ds, dt)) * np.outer(wx, wy).ravel()
            sign = {"u1": 1, "w1": 1, "w0": -1}[face]
            total += sign * flux.sum() / 3.0
        assert abs(total - s.volume()) < 1e-12 * s.volume()

    def test_cylinder_volume_is_length_times_ring_area(self):
        s = ms.cylinder(2.0, 7.0, shape=(3, 8, 4), degree=(2, 3, 2))
        ring = s.isosurface("w", 0.0)
        # area of the section bounded by the u = 1 ring, by Green's theorem with dense Gauss points
        curve = s.isocurve("v", (1.0, 0.0))
        x, wt = np.polynomial.legendre.leggauss(20)
        br = curve.basis.breakpoints
        t = (0.5 * (br[1:, None] - br[:-1, None]) * x + 0.5 * (br[1:, None] + br[:-1, None])).ravel()
        wts = (0.5 * (br[1:, None] - br[:-1, None]) * wt).ravel()
        p, d = curve.evaluate(t), curve.evaluate(t, 1)
        area = 0.5 * np.sum((p[:, 0] * d[:, 1] - p[:, 1] * d[:, 0]) * wts)
        assert ring.control_points.shape == (3, 8, 3)
        assert abs(s.volume() - 7.0 * area) < 1e-12 * s.volume()
        assert abs(s.volume() / (np.pi * 4 * 7) - 1) < 0.01  # close to a true circle

    @pytest.mark.parametrize("case", CASES)
    def test_boundary_flux_equals_det_j_integral(self, case):
        rng = np.random.default_rng(15)
        s = random_solid(rng, **case)
        a, b = s.signed_volume(method="boundary"), s.signed_volume(method="jacobian")
        assert abs(a - b) < 1e-12 * abs(b)
        with pytest.raises(ms.ParameterError, match=r"^method\b") as info:
            s.signed_volume(method="x")
        assert info.value.code == "PARAMETER_INVALID"

    def test_volume_gradient_matches_finite_differences(self):
        rng = np.random.default_rng(10)
        s = random_solid(rng, **CASES[4])
        g = s.volume_gradient()
        h = 1e-5
        for _ in range(6):
            idx = tuple(int(rng.integers(n)) for n in s.control_points.shape)
            a, b = s.control_points.copy(), s.control_points.copy()
            a[idx] += h
            b[idx] -= h
            fd = (s.with_control_points(a).signed_volume() - s.with_control_points(b).signed_volume()) / (2 * h)
            assert abs(g[idx] - fd) < 1e-6 * max(1.0, np.abs(g).max())


class TestCertificate:
    def test_positive_solids(self):
        for s in [ms.box(shape=(4, 4, 4)), ms.cylinder(1.0, 3.0, shape=(4, 8, 5)), ms.tube(1.0, 2.0, 3.0)]:
            cert = s.jacobian_certificate()
            assert cert.status == "positive" and cert.lower_bound > 0

    def test_slabs_do_not_change_the_coefficients(self, monkeypatch):
        """The certificate grid is worked through in w slabs to bound its temporaries: one span a slab and the
        whole grid at once give the same coefficients and samples, and both the span-by-span path's."""
        from myosolid import _solid
        s = random_solid(np.random.default_rng(5), **CASES[0])
        nsp = [b.n_spans for b in s.bases]
        spans = np.stack(np.meshgrid(*(np.arange(n) for n in nsp), indexing="ij"), -1).reshape(-1, 3)
        by_span = s.det_bernstein(spans)
        got = []
        for slab in (1, 1 << 40):
            monkeypatch.setattr(_solid, "CERTIFICATE_SLAB", slab)
            got.append(s.det_bernstein())
        size = np.abs(by_span[0]).max()
        for coef, samples in got:
            assert np.abs(coef - by_span[0]).max() <= 1e-9 * size
            assert np.abs(samples - by_span[1]).max() <= 1e-9 * size

    def test_catches_a_folded_lattice(self):
        s = ms.box(shape=(5, 5, 5), degree=2)
        cp = s.control_points.copy()
        cp[2, 2, 2], cp[3, 2, 2] = cp[3, 2, 2].copy(), cp[2, 2, 2].copy()  # swap two interior points along u
        cp[2, 2, 2, 0] += 0.3
        folded = s.with_control_points(cp)
        cert = folded.jacobian_certificate()
        assert cert.status == "folded" and not cert.positive
        assert folded.det_jacobian(np.array([cert.where]))[0] <= 0

    def test_bound_is_a_bound(self):
        rng = np.random.default_rng(11)
        s = random_solid(rng, **CASES[0])
        cert = s.jacobian_certificate()
        x = rng.random((20000, 3))
        dets = s.det_jacobian(x) / s.volume()
        assert cert.lower_bound <= dets.min() + 1e-12

    def test_refinement_decides_a_tight_case(self):
        # Two interior control points of a quadratic unit box pushed towards each other along x: det J stays
        # positive, but the coarse Bernstein coefficients of the middle spans are negative, so only subdivision
        # can prove it. Interior control points leave the volume at exactly 1, so det J needs no scaling.
        s = ms.box(shape=(4, 4, 4), degree=2)
        cp = s.control_points.copy()
        cp[1, 1, 1, 0] += 0.95
        cp[2, 2, 2, 0] -= 0.95
        s2 = s.with_control_points(cp)
        g = np.linspace(0.0, 1.0, 41)                       # det J by the scipy oracle on a dense grid
        pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        spl = to_scipy(s2)
        J = np.stack([spl(pts, nu=nu) for nu in ((1, 0, 0), (0, 1, 0), (0, 0, 1))], axis=-1)
        dense_min = float(np.linalg.det(J).min())
        assert 0.02 < dense_min < 0.05                      # positive, but tight
        coarse = s2.jacobian_certificate(max_refinements=0)
        assert coarse.status == "undecided" and coarse.refinements == 0
        assert coarse.lower_bound < 0.0 < coarse.min_sampled
        cert = s2.jacobian_certificate(max_refinements=3)
        assert cert.status == "positive" and cert.positive and cert.refinements >= 1
        assert 0.0 < cert.lower_bound <= dense_min          # a bound on the true minimum, below every sample


class TestRefinement:
    @pytest.mark.parametrize("case", CASES[:3] + CASES[4:])
    def test_knot_insertion_and_elevation_keep_the_shape(self, case):
        rng = np.random.default_rng(12)
        s = random_solid(rng, **case)
        x = rng.random((2000, 3))
        ref = s.evaluate(x)
        r = s.insert_knots("u", [0.13, 0.5, 0.61]).insert_knots("v", [0.77]).insert_knots(2, [0.01])
        assert r.shape == (s.shape[0] + 3, s.shape[1] + 1, s.shape[2] + 1)
        assert np.abs(r.evaluate(x) - ref).max() < 1e-12 * np.abs(ref).max()
        e = s.elevate_degree("w").elevate_degree("v", 2)
        assert e.degree == (s.degree[0], s.degree[1] + 2, s.degree[2] + 1)
        assert np.abs(e.evaluate(x) - ref).max() < 1e-12 * np.abs(ref).max()
        assert abs(e.volume() - s.volume()) < 1e-12 * s.volume()

    def test_refined_cylinder_keeps_topology(self):
        s = ms.cylinder(2.0, 5.0)
        r = s.refined(3)
        assert r.topology == "cylinder"
        assert np.abs(r.control_points[0] - r.control_points[0, :1]).max() < 1e-12

    def test_subvolume(self):
        s = ms.cylinder(2.0, 5.0, shape=(4, 10, 6))
        rng = np.random.default_rng(13)
        x = rng.random((500, 3))
        sub = s.subvolume(u=(0.2, 0.9), v=(0.1, 0.6), w=(0.3, 0.5))
        mapped = np.array([0.2, 0.1, 0.3]) + x * [0.7, 0.5, 0.2]
        assert sub.periodic == (False, False, False)
        assert np.abs(sub.evaluate(x) - s.evaluate(mapped)).max() < 1e-12
        whole_w = s.subvolume(w=(0.0, 0.5))
        assert whole_w.topology == "cylinder"
        assert abs(whole_w.volume() - s.volume() / 2) < 1e-12 * s.volume()


class TestCurvesAndSurfaces:
    def test_isocurve_is_exact(self):
        rng = np.random.default_rng(14)
        s = random_solid(rng, **CASES[4])
        c = s.fibre(0.3, 0.8)
        w = rng.random(100)
        ref = s.evaluate(np.stack([np.full(100, 0.3), np.full(100, 0.8), w], -1))
        assert np.abs(c.evaluate(w) - ref).max() < 1e-12
        cu = s.isocurve("u", (0.8, 0.4))
        assert np.abs(cu.evaluate([0.25]) - s.evaluate([[0.25, 0.8, 0.4]])).max() < 1e-12

    def test_fibre_length_of_straight_cylinder(self):
        s = ms.cylinder(2.0, 9.0)
        for u, v in [(0.0, 0.0), (0.5, 0.3), (1.0, 0.9)]:
            assert abs(s.fibre(u, v).length() - 9.0) < 1e-12

    def test_isosurface_and_outward_normals(self):
        s = ms.cylinder(2.0, 5.0, shape=(4, 10, 5))
        st = np.array([[0.3, 0.5], [0.0, 0.0], [0.9, 0.2]])
        n_top = s.boundary_normals("w1", st)
        assert np.allclose(n_top, [0, 0, 1], atol=1e-12)  # includes the collapsed axis point (u = 0)
        n_bot = s.boundary_normals("w0", st)
        assert np.allclose(n_bot, [0, 0, -1], atol=1e-12)
        side = s.boundary_normals("u1", st)
        p = s.boundary_surface("u1").evaluate(st)
        radial = p[:, :2] / np.linalg.norm(p[:, :2], axis=1, keepdims=True)
        assert np.all(np.einsum("nd,nd->n", side[:, :2], radial) > 0.99)
        assert np.allclose(side[:, 2], 0, atol=1e-12)


class TestTopology:
    def test_inferred(self):
        assert ms.cylinder().topology == "cylinder"
        assert ms.tube().topology == "tube"
        assert ms.box().topology == "box"
        c = ms.cylinder()
        inferred = ms.BSplineSolid(c.degree, c.knots, c.control_points, c.periodic)
        assert inferred.topology == "cylinder"

    def test_cylinder_needs_a_collapsed_axis(self):
        t = ms.tube()
        with pytest.raises(ms.TopologyError) as info:
            ms.BSplineSolid(t.degree, t.knots, t.control_points, t.periodic, topology="cylinder")
        assert info.value.code == "AXIS_NOT_COLLAPSED"

    def test_box_cannot_be_periodic(self):
        c = ms.cylinder()
        with pytest.raises(ms.TopologyError) as info:
            ms.BSplineSolid(c.degree, c.knots, c.control_points, c.periodic, topology="box")
        assert info.value.code == "TOPOLOGY_PERIODIC"


class TestSolidErrors:
    def _args(self):
        s = ms.box(shape=(4, 5, 6), degree=(3, 2, 1))
        return dict(degree=s.degree, knots=list(s.knots), control_points=s.control_points)

    def test_wrong_lattice_shape_names_axis(self):
        a = self._args()
        a["control_points"] = np.zeros((4, 6, 6, 3))
        with pytest.raises(ms.ShapeError, match=r"control points in v\b") as info:
            ms.BSplineSolid(**a)
        assert info.value.code == "LATTICE_SHAPE"

    def test_wrong_trailing_dimension(self):
        a = self._args()
        a["control_points"] = np.zeros((4, 5, 6, 2))
        with pytest.raises(ms.ShapeError, match=r"^control points\b") as info:
            ms.BSplineSolid(**a)
        assert info.value.code == "SHAPE_INVALID"

    def test_non_finite_control_point(self):
        a = self._args()
        cp = np.array(a["control_points"])
        cp[1, 2, 3, 0] = np.nan
        a["control_points"] = cp
        with pytest.raises(ms.ShapeError, match=r"point \(1, 2, 3\)") as info:
            ms.BSplineSolid(**a)
        assert info.value.code == "CONTROL_POINT_NOT_FINITE"

    def test_bad_knots_name_axis(self):
        a = self._args()
        a["knots"][2] = [0, 0, 1, 0.5, 1, 1, 1, 1]
        with pytest.raises(ms.KnotError, match=r"knots in w\b") as info:
            ms.BSplineSolid(**a)
        assert info.value.code == "KNOT_DECREASING"
        a = self._args()
        a["knots"][1] = [0, 0, 0, 1, 1]
        with pytest.raises(ms.KnotError, match=r"knots in v\b") as info:
            ms.BSplineSolid(**a)
        assert info.value.code == "KNOT_COUNT"

    def test_degree_zero_names_axis(self):
        a = self._args()
        a["degree"] = (3, 0, 1)
        with pytest.raises(ms.ParameterError, match=r"degree in v\b") as info:
            ms.BSplineSolid(**a)
        assert info.value.code == "DEGREE_INVALID"

    def test_bad_params(self):
        s = ms.box()
        with pytest.raises(ms.ShapeError, match=r"^params\b") as info:
            s.evaluate(np.zeros((4, 2)))
        assert info.value.code == "SHAPE_INVALID"
        with pytest.raises(ms.ParameterError, match=r"parameters in w\b") as info:
            s.evaluate([[0.5, 0.5, 1.5]])
        assert info.value.code == "PARAMETER_OUT_OF_DOMAIN"
        with pytest.raises(ms.ParameterError, match=r"parameters in v\b") as info:
            s.jacobian([[0.5, np.nan, 0.5]])
        assert info.value.code == "PARAMETER_NOT_FINITE"

    def test_errors_carry_codes(self):
        with pytest.raises(ms.MyosolidError) as info:
            ms.BSplineBasis(2, [0, 0, 1, 1])
        assert info.value.code == "KNOT_COUNT"
