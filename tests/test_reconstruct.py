"""Reconstruction: slicing, CVSFs from contours and from bundles, and the real Visible Human meshes."""

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

import myosolid as ms
from myosolid._contours import ContourStack, loops_at, read_mesh, slice_mesh
from myosolid._cvsf import BundleCVSF, ContourCVSF, read_bundles
from myosolid._fit import fit_solid
from myosolid._reconstruct import closest_points, reconstruct_mesh
from myosolid.cli import main

from .loft_oracle import loft_mesh
from .tubes import capped_loft, zigzag_tube

SOURCES = Path(__file__).resolve().parents[1] / "muscles" / "sources"
MESHES = {
    "VHF soleus": SOURCES / "visible-human-du-soleus" / "VHF_Right_Muscle_Soleus_smooth.stl.xz",
    "VHM soleus": SOURCES / "visible-human-du-soleus" / "VHM_Right_Muscle_Soleus_smooth.stl.xz",
    "VHM medial gastrocnemius": SOURCES / "visible-human-du-leg" / "VHM_Right_Muscle_GastrocnemiusMedial_smooth.stl.xz",
    "VHM tibialis anterior": SOURCES / "visible-human-du-leg" / "VHM_Right_Muscle_TibialisAnterior_smooth.stl.xz",
    "BodyParts3D soleus": SOURCES / "bodyparts3d-soleus" / "FMA22558.stl.xz",
}


def _two_sided(a, b, n: int = 6000) -> tuple[float, float]:
    """Mean and p95 of the two-sided distance between two closed meshes: points uniform by area on each,
    trimesh's own closest-point query on the other (not the library's distance routine)."""
    pa, _ = trimesh.sample.sample_surface(a, n, seed=3)
    pb, _ = trimesh.sample.sample_surface(b, n, seed=4)
    d = np.concatenate([trimesh.proximity.closest_point(b, pa)[1], trimesh.proximity.closest_point(a, pb)[1]])
    return float(d.mean()), float(np.percentile(d, 95))


def _perimeter(loop) -> float:
    return float(np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1).sum())


class TestSlicing:
    def test_cylinder_mesh_gives_circles(self):
        mesh = trimesh.creation.cylinder(radius=10.0, height=100.0, sections=256)
        stack = slice_mesh(mesh, 10.0)
        assert stack.heights[0] == pytest.approx(-49.5) and stack.heights[-1] == pytest.approx(49.5)
        assert np.allclose(np.diff(stack.heights[1:-1]), 10.0)
        for c, h in zip(stack.contours, stack.heights, strict=True):
            r = np.linalg.norm(c[:, :2], axis=1)
            assert r.max() <= 10.0 + 1e-9 and r.min() > 10.0 * np.cos(np.pi / 256) - 1e-9
            assert np.allclose(c[:, 2], h)

    def test_section_areas_of_a_prism_and_a_muscle(self):
        """Section areas from oriented face segments (no loops traced): a 256-gon prism's exact area, either winding,
        and a real muscle's against the loops the slicer traces (a second algorithm)."""
        from myosolid._contours import SectionAreas, loop_area, loops_at
        prism = trimesh.creation.cylinder(radius=10.0, height=100.0, sections=256)
        exact = 0.5 * 256 * 100.0 * np.sin(2 * np.pi / 256)
        for faces in (prism.faces, prism.faces[:, ::-1]):
            areas = SectionAreas(prism.vertices, faces, 2)
            assert [areas(h) for h in (-30.0, 0.0, 41.3)] == pytest.approx([exact] * 3, rel=1e-12)
        mesh = read_mesh(MESHES["VHF soleus"])
        v, e, fe = np.asarray(mesh.vertices), np.asarray(mesh.edges_unique), np.asarray(mesh.faces_unique_edges)
        areas = SectionAreas(mesh.vertices, mesh.faces, 2)
        z = mesh.vertices[:, 2]
        for h in np.linspace(z.min(), z.max(), 12)[1:-1]:
            traced = sum(abs(loop_area(lp, 2)) for lp in loops_at(v, e, fe, 2, float(h)))
            assert areas(h) == pytest.approx(traced, rel=1e-10)
        assert areas(z.max() + 1.0) == 0.0
        with warnings.catch_warnings():       # edges the plane does not cut are not a numerical event
            warnings.simplefilter("error")
            sphere = trimesh.creation.icosphere(3, radius=50.0)
            assert SectionAreas(sphere.vertices, sphere.faces, 2)(0.1) > 0

    def test_section_areas_when_the_nudged_plane_meets_other_faces(self):
        """A vertex on the plane moves the plane up a few billionths; faces it then cuts count too. A unit box
        whose roof rises from 2 to 10 eps along x, with a vertex at z = 1 on an edge, cut at z = 1: the traced
        loops (the slicer's own rule) and the segments agree."""
        from myosolid._contours import SectionAreas, loop_area, loops_at
        box = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
        v, faces = box.vertices.copy(), box.faces.copy()
        top = v[:, 2] == 1
        v[top, 2] = 1 + np.where(v[top, 0] == 0, 2, 10) * 1e-9
        a = int(np.flatnonzero((v[:, 0] == 0) & (v[:, 1] == 0) & (v[:, 2] == 0))[0])
        b = int(np.flatnonzero((v[:, 0] == 0) & (v[:, 1] == 0) & (v[:, 2] > 0))[0])
        m = len(v)
        v = np.vstack([v, [0.0, 0.0, 1.0]])
        split = []
        for tri in faces.tolist():
            if a in tri and b in tri:            # the edge a-b becomes a-m-b, the winding kept
                c = next(x for x in tri if x not in (a, b))
                first, second = (a, b) if (tri.index(a) + 1) % 3 == tri.index(b) else (b, a)
                split += [[first, m, c], [m, second, c]]
            else:
                split.append(tri)
        mesh = trimesh.Trimesh(v, np.array(split), process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent
        vv, e, fe = np.asarray(mesh.vertices), np.asarray(mesh.edges_unique), np.asarray(mesh.faces_unique_edges)
        traced = sum(abs(loop_area(lp, 2)) for lp in loops_at(vv, e, fe, 2, 1.0))
        assert traced > 0 and SectionAreas(mesh.vertices, mesh.faces, 2)(1.0) == pytest.approx(traced, rel=1e-9)

    @pytest.mark.parametrize("name", ["VHF soleus", "VHM tibialis anterior"])
    def test_cuts_agree_with_trimesh(self, name):
        """The slicer against trimesh's own plane cut (a second algorithm): the same cut points, one loop edge per
        cut face, the same length, at levels through a real muscle."""
        mesh = read_mesh(MESHES[name])
        z = mesh.vertices[:, 2]
        heights = np.linspace(z.min(), z.max(), 14)[1:-1] + 0.37   # off any vertex, as trimesh needs
        v, e, fe = np.asarray(mesh.vertices), np.asarray(mesh.edges_unique), np.asarray(mesh.faces_unique_edges)
        for h in heights:
            ours = loops_at(v, e, fe, 2, float(h))
            segs = trimesh.intersections.mesh_plane(mesh, plane_normal=[0.0, 0.0, 1.0], plane_origin=[0.0, 0.0, h])
            edges_ours = np.concatenate([np.stack([lp, np.roll(lp, -1, axis=0)], 1) for lp in ours])
            assert len(edges_ours) == len(segs)                      # one loop edge per face the plane cuts
            length = float(np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1).sum())
            assert sum(_perimeter(lp) for lp in ours) == pytest.approx(length, rel=1e-9)
            # the same cut points: every segment end is a vertex of one of our loops
            d, _ = cKDTree(np.concatenate(ours)).query(segs.reshape(-1, 3))
            assert d.max() < 1e-9 * float(np.ptp(mesh.vertices))

    def test_multi_loop_policy_is_reported_or_refused(self):
        a = trimesh.creation.box((20, 20, 100))
        b = trimesh.creation.box((5, 5, 30))
        b.apply_translation((30, 0, 20))
        mesh = trimesh.util.concatenate([a, b])
        stack = slice_mesh(mesh, 10.0)
        assert len(stack.events) >= 2
        ev = stack.events[0]
        assert ev["loops"] == 2 and ev["kept_area_mm2"] == pytest.approx(400.0) and \
            ev["dropped_area_mm2"] == pytest.approx(25.0)
        with pytest.raises(ms.ReconstructionError) as info:
            slice_mesh(mesh, 10.0, multi_loop="refuse")
        assert info.value.code == "CONTOUR_MULTI_LOOP"

    def test_bad_meshes_have_codes(self, tmp_path):
        open_mesh = trimesh.creation.box((1, 1, 1))
        open_mesh.faces = open_mesh.faces[:-2]
        p = tmp_path / "open.stl"
        open_mesh.export(p)
        with pytest.raises(ms.ReconstructionError) as info:
            read_mesh(p)
        assert info.value.code == "MESH_NOT_CLOSED"
        bad = tmp_path / "bad.stl.xz"
        bad.write_bytes(b"not xz at all")
        with pytest.raises(ms.ReconstructionError) as info:
            read_mesh(bad)
        assert info.value.code == "MESH_UNREADABLE"
        with pytest.raises(ms.ParameterError, match=r"^spacing\b") as info:
            slice_mesh(trimesh.creation.box((1, 1, 10)), -1.0)
        assert info.value.code == "PARAMETER_INVALID"


class TestContourCVSF:
    def _cone_contours(self, rng, reverse_some=True):
        out = []
        for k, z in enumerate(np.linspace(0.0, 60.0, 7)):
            r = 10.0 - 0.1 * z
            n = 60 + 7 * k
            t = (np.arange(n) + 0.4 * rng.random(n)) / n * 2 * np.pi + rng.random() * 2 * np.pi  # random start
            ring = np.stack([r * np.cos(t) + 0.05 * z, r * np.sin(t), np.full_like(t, z)], -1)
            out.append(ring[::-1] if reverse_some and k % 2 else ring)
        return out

    def test_cone_is_reproduced_and_untwisted(self):
        rng = np.random.default_rng(0)
        cv = ContourCVSF(self._cone_contours(rng), ring_points=48)
        v = np.linspace(0, 1, 50, endpoint=False)
        for w in (0.0, 0.37, 1.0):
            pts = cv(np.stack([np.ones(50), v, np.full(50, w)], -1))
            z = pts[:, 2]
            assert np.allclose(z, 60.0 * w, atol=1e-9)  # iso-w sections are planar at their height
            r = np.linalg.norm(pts[:, :2] - [0.05 * z[0], 0.0], axis=1)
            assert np.abs(r - (10.0 - 0.1 * z)).max() < 0.05  # on the cone (polygons of 40+ points)
        # no twist: one v gives the same angle on every contour
        ang = []
        for w in cv.w_params:
            p = cv(np.array([[1.0, 0.3, w]]))[0]
            ang.append(np.arctan2(p[1], p[0] - 0.05 * p[2]))  # about the contour's centre
        assert np.ptp(np.unwrap(ang)) < np.radians(3.0)
        assert np.allclose(cv(np.array([[0.0, 0.7, 0.5]]))[0], cv.axis.evaluate([0.5])[0])

    def test_orientation_makes_a_right_handed_solid(self):
        cv = ContourCVSF(self._cone_contours(np.random.default_rng(1)), ring_points=24)
        solid, fit, samples = fit_solid(cv, shape=(4, 24, 8), degree=(2, 3, 3))
        assert solid.signed_volume() > 0 and solid.jacobian_certificate().positive
        assert np.abs(solid.evaluate(fit.sample_parameters) - samples).max() < 1e-9 * np.ptp(samples)
        # the volume of the frustum-like cone stack (the solid spans the first to the last contour)
        h, r0, r1 = 60.0, 10.0, 4.0
        assert solid.volume() == pytest.approx(np.pi * h / 3 * (r0 * r0 + r0 * r1 + r1 * r1), rel=0.01)

    def test_several_contour_sets_give_one_solid_each(self):
        rng = np.random.default_rng(2)
        cone = self._cone_contours(rng, reverse_some=False)
        beside = [c + [40.0, 0.0, 0.0] for c in self._cone_contours(rng)]
        out = ms.fit_contour_sets({"posterior": cone, "anterior": beside}, shape=(4, 24, 8))
        assert set(out) == {"posterior", "anterior"}
        a, b = out["posterior"][0], out["anterior"][0]
        assert a.volume() == pytest.approx(b.volume(), rel=0.01)
        assert b.evaluate([[0.0, 0.0, 0.0]])[0, 0] > 30.0 > a.evaluate([[0.0, 0.0, 0.0]])[0, 0]

    def test_errors(self):
        with pytest.raises(ms.ReconstructionError) as info:
            ContourCVSF([np.eye(3)] * 2)
        assert info.value.code == "CONTOUR_TOO_FEW"
        with pytest.raises(ms.ShapeError, match=r"^contour 1\b") as info:
            ContourCVSF([np.ones((5, 3)), np.ones((5, 2)), np.ones((5, 3))])
        assert info.value.code == "SHAPE_INVALID"


class TestBundleCVSF:
    """Bundles here are synthetic: generated from a known twisted, tapering solid, then recovered."""

    @staticmethod
    def _known(u, v, w, twist=0.6):
        """Straight oblique fibres between two circles, the second smaller and turned by ``twist``."""
        a = 2 * np.pi * v
        cap1 = np.stack([20.0 * np.cos(a), 20.0 * np.sin(a), np.zeros_like(a)], -1)
        cap2 = np.stack([12.0 * np.cos(a + twist), 12.0 * np.sin(a + twist), np.full_like(a, 80.0)], -1)
        axis = np.stack([np.zeros_like(w), np.zeros_like(w), 80.0 * w], -1)
        w, u = w[..., None], u[..., None]
        return (1 - u) * axis + u * ((1 - w) * cap1 + w * cap2)

    def test_fibres_are_recovered(self, tmp_path):
        b = 32
        v = (np.arange(b) + 0.5) / b
        starts = self._known(np.ones(b), v, np.zeros(b))
        ends = self._known(np.ones(b), v, np.ones(b))
        lines = ["bundle,group,index,x,y,z"]
        for i in np.random.default_rng(0).permutation(b):  # any order in the file
            for j, p in ((0, starts[i]), (1, ends[i])):
                lines.append(f"b{i},posterior,{j},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}")
        path = tmp_path / "synthetic_bundles.csv"
        path.write_text("\n".join(lines) + "\n")
        bundles = read_bundles(path)
        assert len(bundles) == b and {x.group for x in bundles} == {"posterior"}
        cv = BundleCVSF.from_bundles(bundles)
        solid, fit, samples = fit_solid(cv, shape=(4, b, 6), degree=(2, 3, 3))
        assert solid.jacobian_certificate().positive
        for i, bd in enumerate(bundles):
            vb = cv.v_params[i]
            f = solid.fibre(1.0, vb)
            assert np.abs(f.evaluate([0.0])[0] - bd.points[0]).max() < 1e-9
            assert np.abs(f.evaluate([1.0])[0] - bd.points[-1]).max() < 1e-9
            mid = f.evaluate([0.5])[0]
            assert np.abs(mid - 0.5 * (bd.points[0] + bd.points[-1])).max() < 1e-9  # straight, as the bundle
        # between bundles: fibre directions of the known solid, to a fraction of a degree
        rng = np.random.default_rng(1)
        uvw = np.stack([rng.uniform(0.3, 1.0, 200), rng.random(200), rng.random(200)], -1)
        # parameters of the known solid: v shifted by the order the CVSF chose
        order_shift = cv.v_params[np.argmin([np.linalg.norm(x.points[0] - starts[0]) for x in bundles])] - v[0]
        known_w = np.gradient(self._known(uvw[:, 0:1] * np.ones((1, 3)), (uvw[:, 1:2] - order_shift) +
                                          np.zeros((1, 3)), uvw[:, 2:3] + [[-1e-4, 0.0, 1e-4]]), axis=1)[:, 1]
        got = solid.jacobian(uvw)[:, :, 2]
        cos = np.einsum("nd,nd->n", got, known_w) / np.linalg.norm(got, axis=1) / np.linalg.norm(known_w, axis=1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.5

    def test_bundles_at_several_depths_are_refused_not_folded(self):
        """Outer and inner bundles: the profile turns back, the radial blend would fold; refused with a code."""
        b = 24
        v = (np.arange(b) + 0.5) / b
        depth = np.where(np.arange(b) % 3 == 0, 0.5, 1.0)
        starts = self._known(depth, v, np.zeros(b))
        ends = self._known(depth, v, np.ones(b))
        with pytest.raises(ms.ReconstructionError, match="--bundles") as e:
            BundleCVSF(starts, ends)
        assert e.value.code == "BUNDLES_NOT_OUTER"
        # bundles stacked at the same angles, at two depths: refused too
        both = np.concatenate([self._known(np.ones(12), v[::2], np.zeros(12)),
                               self._known(np.full(12, 0.6), v[::2] + 1e-3, np.zeros(12))])
        with pytest.raises(ms.ReconstructionError, match="outer surface") as e:
            BundleCVSF(both, both + [0.0, 0.0, 80.0])
        assert e.value.code == "BUNDLES_NOT_OUTER"
        # the outer ones alone still give the exact dissection-style solid
        outer = depth == 1.0
        cv = BundleCVSF(starts[outer], ends[outer])
        solid, _, _ = fit_solid(cv, shape=(4, int(outer.sum()), 6), degree=(2, 3, 3))
        assert solid.jacobian_certificate().positive

    def test_bundle_file_errors(self, tmp_path):
        p = tmp_path / "b.csv"
        p.write_text("a,b\n1,2\n")
        with pytest.raises(ms.ReconstructionError) as info:
            read_bundles(p)
        assert info.value.code == "BUNDLES_INVALID"


class TestThreads:
    def test_reconstruction_runs_on_one_blas_thread_and_restores_the_limit(self):
        """One BLAS thread inside reconstruction (results the same to the bit on any machine), the caller's
        limit back afterwards."""
        threadpoolctl = pytest.importorskip("threadpoolctl")

        def blas_threads():
            return sorted({i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"})

        seen = []
        mesh = trimesh.creation.cylinder(radius=10.0, height=100.0, sections=64)
        with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
            outside = blas_threads()
            reconstruct_mesh(mesh, spacing=10.0, shape="uniform", report=False, progress=lambda m: seen.append(
                blas_threads()))
            assert blas_threads() == outside
        assert seen and all(s == [1] for s in seen) and outside   # outside: 2 where the machine has the cores


class TestClosestPoints:
    def test_against_analytic_sphere(self):
        sphere = trimesh.creation.icosphere(subdivisions=5, radius=10.0)
        rng = np.random.default_rng(0)
        q = rng.normal(size=(500, 3))
        q *= (rng.uniform(5, 15, 500) / np.linalg.norm(q, axis=1))[:, None]
        _, d = closest_points(sphere, q)
        assert np.abs(d - np.abs(np.linalg.norm(q, axis=1) - 10.0)).max() < 0.01  # icosphere chord error
        ref = trimesh.proximity.closest_point_naive(sphere, q[:50])[1]
        assert np.abs(d[:50] - ref).max() < 1e-9

    def test_long_slivers_are_split_not_searched_whole(self):
        """A mesh of long slivers (a capsule's side, a CAD export) beside small triangles: exact against trimesh's
        naive search, and the split surface keeps its area."""
        from myosolid._reconstruct import _split_long
        mesh = trimesh.util.concatenate([trimesh.creation.box((2.0, 2.0, 200.0)),
                                         trimesh.creation.icosphere(3, radius=3.0).apply_translation((0, 0, 110))])
        split = _split_long(np.asarray(mesh.triangles))
        area = 0.5 * np.linalg.norm(np.cross(split[:, 1] - split[:, 0], split[:, 2] - split[:, 0]), axis=1).sum()
        assert len(split) > len(mesh.faces) and area == pytest.approx(mesh.area, rel=1e-12)
        q = np.random.default_rng(1).uniform([-5, -5, -110], [5, 5, 120], (300, 3))
        _, d = closest_points(mesh, q)
        ref = trimesh.proximity.closest_point_naive(mesh, q)[1]
        assert np.abs(d - ref).max() < 1e-9

    def test_small_and_large_triangles_together(self):
        """A fine sphere beside a coarse one (triangles 20x larger, not slivers, so not split): the two size groups
        are searched apart and the result is still exact against trimesh's naive search, for points near either,
        between them and far away."""
        fine = trimesh.creation.icosphere(5, radius=5.0)
        coarse = trimesh.creation.icosphere(1, radius=12.0).apply_translation((30.0, 0, 0))
        mesh = trimesh.util.concatenate([fine, coarse])
        rng = np.random.default_rng(2)
        q = np.vstack([rng.normal(size=(150, 3)) * 6.0, rng.normal(size=(150, 3)) * 13.0 + (30.0, 0, 0),
                       rng.uniform([-10, -10, -10], [45, 10, 10], (100, 3))])
        p, d = closest_points(mesh, q)
        ref_p, ref_d = trimesh.proximity.closest_point_naive(mesh, q)[:2]
        assert np.abs(d - ref_d).max() < 1e-9
        assert np.abs(np.linalg.norm(p - q, axis=1) - d).max() < 1e-9


def _source_mesh_volume(path: Path) -> float:
    """The enclosed volume of a compressed STL, read here (lzma, trimesh's parser only) and summed as signed
    tetrahedra from the origin (divergence theorem): independent of the library's mesh reading and report."""
    import lzma
    with lzma.open(path) as fh:
        mesh = trimesh.load(trimesh.util.wrap_as_stream(fh.read()), file_type="stl", force="mesh", process=False)
    a, b, c = (np.asarray(mesh.triangles)[:, k] for k in range(3))
    return abs(float(np.einsum("ij,ij->", a, np.cross(b, c))) / 6.0)


@pytest.fixture(scope="module")
def reconstructions():
    cache = {}

    def get(name):
        if name not in cache:
            try:
                cache[name] = reconstruct_mesh(MESHES[name], spacing=10.0)
            except ms.ReconstructionError as exc:
                cache[name] = exc
        return cache[name]
    return get


def _section_det(solid, u, v, w, h: float = 1e-6) -> np.ndarray:
    """In-plane det of (x_u, x_v) of a solid's section at w, by finite differences of positions: (len(u), len(v))."""
    uu, vv = np.meshgrid(u, v, indexing="ij")
    pts = np.stack([uu.ravel(), vv.ravel(), np.full(uu.size, w)], -1)
    x = solid.evaluate(pts).reshape(len(u), len(v), 3)
    xu = (x - solid.evaluate(pts - [h, 0.0, 0.0]).reshape(x.shape)) / h
    xv = np.gradient(x, v, axis=1)
    return xu[..., 0] * xv[..., 1] - xu[..., 1] * xv[..., 0]


def _revolved(profile_z, profile_r, sections: int = 256, ellipse: float = 1.0) -> trimesh.Trimesh:
    """A closed surface of revolution (optionally squashed to an ellipse) from a profile r(z), capped flat."""
    t = np.arange(sections) / sections * 2 * np.pi
    rings = [np.stack([r * np.cos(t), ellipse * r * np.sin(t), np.full(sections, z)], -1)
             for z, r in zip(profile_z, profile_r, strict=True)]
    v = np.vstack(rings + [[0, 0, profile_z[0]], [0, 0, profile_z[-1]]])
    n, k = sections, len(rings)
    faces = []
    for j in range(k - 1):
        for i in range(n):
            a, b, c, d = j * n + i, j * n + (i + 1) % n, (j + 1) * n + i, (j + 1) * n + (i + 1) % n
            faces += [[a, b, d], [a, d, c]]
    for i in range(n):
        faces += [[k * n, (i + 1) % n, i], [k * n + 1, (k - 1) * n + i, (k - 1) * n + (i + 1) % n]]
    mesh = trimesh.Trimesh(v, np.array(faces), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


class TestLatticeByTolerance:
    def test_contour_knots_put_one_function_at_each_contour(self):
        rng = np.random.default_rng(2)
        w = np.concatenate([[0.0], np.sort(rng.uniform(0.05, 0.95, 14)), [1.0]])
        w = np.unique(np.round(w, 3))
        from myosolid._reconstruct import contour_knots
        basis = contour_knots(w)
        m = basis.maxima()
        assert basis.n == len(w) and m[0] == 0.0 and m[-1] == 1.0
        assert np.all(np.diff(m) > 0)
        # each maximum lies between its contour's neighbours (Schoenberg-Whitney: the collocation is regular)
        assert np.all(m[1:-1] > w[:-2]) and np.all(m[1:-1] < w[2:])
        assert np.linalg.cond(basis.dense(m)) < 1e3

    def test_rims_are_the_least_squares_rings(self):
        """The rim samples of a lattice chosen by tolerance: interpolated in the ring basis (collocation at the
        maxima, solved here) they give the spline whose residual to the lateral ring is orthogonal to every basis
        function (the normal equations); the heights are the planes' exactly; and they are closer to the contours
        than the samples of the lateral surface itself (measured in the planes)."""
        from myosolid._basis import BSplineBasis, uniform_knots
        from myosolid._reconstruct import (
            CURVATURE_SPACING,
            LATERAL_POINTS,
            RING_FIT_POINTS,
            _plane_w,
            fitted_rims,
            plane_distances,
        )
        stack = slice_mesh(read_mesh(MESHES["VHF soleus"]), 10.0)
        cvsf = ContourCVSF(stack.contours, ring_points=LATERAL_POINTS, radial="linear", axis="centroid",
                           curvature_spacing=CURVATURE_SPACING, w_params=_plane_w(stack.heights))
        for n_v in (16, 24):
            bv = BSplineBasis(3, uniform_knots(n_v, 3, periodic=True), periodic=True, axis="v")
            rims = fitted_rims(cvsf, bv, cvsf.w_params, 2)
            assert rims.shape == (n_v, len(stack.heights), 3)
            plain = cvsf.lateral.evaluate_grid(bv.maxima(), cvsf.w_params)
            assert np.array_equal(rims[..., 2], plain[..., 2])       # the lateral surface's heights: the planes'
            assert np.abs(rims[..., 2] - stack.heights).max() <= 1e-9
            coef = np.linalg.solve(bv.dense(bv.maxima()), rims.reshape(n_v, -1))
            dense = np.arange(RING_FIT_POINTS * n_v) / (RING_FIT_POINTS * n_v)
            b = bv.dense(dense)
            residual = b @ coef - cvsf.lateral.evaluate_grid(dense, cvsf.w_params).reshape(len(dense), -1)
            assert np.abs(b.T @ residual).max() <= 1e-9 * np.abs(b.T @ (b @ coef)).max()
            fine = bv.dense(np.arange(512) / 512)
            for samples, name in ((rims, "fitted"), (plain, "plain")):
                ring = fine @ np.linalg.solve(bv.dense(bv.maxima()), samples.reshape(n_v, -1))
                ring = ring.reshape(512, len(stack.heights), 3)
                d = np.concatenate([plane_distances(c, ring[:, k], 2) for k, c in enumerate(stack.contours)])
                if name == "fitted":
                    fitted = (d.mean(), np.percentile(d, 95))
            assert fitted[0] < d.mean() and fitted[1] < np.percentile(d, 95)

    def test_plane_distances_between_concentric_circles(self):
        from myosolid._reconstruct import plane_distances
        t = np.arange(4000) / 4000 * 2 * np.pi
        a = np.stack([10.0 * np.cos(t), 10.0 * np.sin(t), np.zeros_like(t)], -1)
        b = np.stack([10.5 * np.cos(t), 10.5 * np.sin(t), np.zeros_like(t)], -1)
        d = plane_distances(a, b, 2)
        # both loops are cut into 0.25 mm chords: a chord's sagitta 0.25^2 / (8 r) < 8e-4 mm is the only error
        assert d.min() == pytest.approx(0.5, abs=8e-4) and d.max() == pytest.approx(0.5, abs=8e-4)
        assert d.size == pytest.approx((2 * np.pi * 10 + 2 * np.pi * 10.5) / 0.25, rel=0.01)
        # a loop a million times larger (a mesh in the wrong units) is sampled at most 20,000 times
        big = plane_distances(a * 1e6, b * 1e6, 2)
        assert 2 * 19000 <= big.size <= 2 * 20001 and big.min() == pytest.approx(0.5e6, rel=1e-3)

    def test_arc_map_is_arc_length_at_zero_and_follows_bends(self):
        from myosolid._cvsf import _arc_map
        t = np.arange(1024) / 1024 * 2 * np.pi
        ellipse = np.stack([30.0 * np.cos(t), 6.0 * np.sin(t), np.zeros_like(t)], -1)[None]
        v = np.linspace(0.0, 1.0, 97)[:-1]
        assert np.array_equal(_arc_map(ellipse, 0.0)(v), v)
        s = _arc_map(ellipse, 0.8)(v)
        assert np.all(np.diff(s) > 0)
        # points crowd at the bends (the ends of the long axis, arc fractions 0 and 0.5) and thin out on the flats
        step = np.diff(np.r_[s, s[0] + 1.0])
        bend = step[np.argmin(np.abs(s - 0.5))]
        flat = step[np.argmin(np.abs(s - 0.25))]
        assert bend < 0.5 * flat

    def test_polygon_parity_agrees_with_matplotlib(self):
        from matplotlib.path import Path as MplPath

        from myosolid._cvsf import _inside_polygon
        t = np.linspace(0, 2 * np.pi, 77, endpoint=False)
        star = np.stack([(5 + 3 * np.cos(5 * t)) * np.cos(t), (5 + 3 * np.cos(5 * t)) * np.sin(t)], -1)
        q = np.random.default_rng(1).uniform(-9, 9, (5000, 2))
        assert np.array_equal(_inside_polygon(q, star), MplPath(star).contains_points(q))

    def test_a_bump_between_planes_gets_a_plane_and_an_ellipse_few_points(self):
        z = np.linspace(0.0, 80.0, 321)
        # a spindle with rounded tips and a narrow bulge midway between the 40 and 50 mm planes
        r = 8.0 * np.sqrt(np.clip(1.0 - ((z - 40.0) / 40.0) ** 2, 0.002, None)) + 3.0 * np.exp(
            -0.5 * ((z - 45.0) / 1.5) ** 2)
        mesh = _revolved(z, r, ellipse=0.7)
        rec = reconstruct_mesh(mesh, spacing=10.0, tolerance=0.3, n_surface=6000)
        lat = rec.report["parameters"]["lattice"]
        assert any(40.0 < h < 50.0 for h in lat["inserted_planes_mm"])
        assert lat["ring_points"] <= 28      # a smooth ellipse needs few points a ring
        d = rec.report["surface_distance"]["both"]
        assert d["p95_mm"] <= 0.3 and d["mean_mm"] <= 0.1, d
        assert rec.report["jacobian"]["status"] == "positive"
        # the mesh's volume by revolution of the profile (trapezoidal frusta), independent of the report
        frusta = np.pi / 3 * np.diff(z) * (r[:-1] ** 2 + r[:-1] * r[1:] + r[1:] ** 2) * 0.7
        assert rec.solid.volume() == pytest.approx(frusta.sum(), rel=0.01)
        # met; the contour planes stay a little over the ring's 35 % share, where more ring points no longer paid
        assert lat["met"] and lat["met_in_planes"] and lat["stopped"].startswith("the targets are met")
        assert lat["rounds"][-1]["at_contours"]["p95_mm"] <= 0.4 * 0.3
        for bad in (-1.0, 0.0, 0.001, float("nan"), "abc"):
            with pytest.raises(ms.ParameterError) as info:
                reconstruct_mesh(mesh, spacing=10.0, tolerance=bad)
            assert info.value.code == "PARAMETER_INVALID"
        with pytest.raises(ms.ParameterError):
            reconstruct_mesh(mesh, spacing=10.0, tolerance=0.3, shape=(4, 24, 10))
        fixed = reconstruct_mesh(mesh, spacing=10.0, shape=(4, 16, 10), report=True, n_surface=2000)
        assert fixed.report["parameters"]["lattice"] == {"fixed": [4, 16, 10], "w_knots": "uniform"}

    def _bump(self):
        z = np.linspace(0.0, 80.0, 321)
        r = 8.0 * np.sqrt(np.clip(1.0 - ((z - 40.0) / 40.0) ** 2, 0.002, None)) + 3.0 * np.exp(
            -0.5 * ((z - 45.0) / 1.5) ** 2)
        return _revolved(z, r, ellipse=0.7)

    def test_inserted_planes_follow_the_multi_loop_policy(self):
        # a small separate body between the 40 and 50 mm planes: only the plane inserted at 45 mm cuts it
        blob = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
        blob.apply_translation([20.0, 0.0, 45.0])
        mesh = trimesh.util.concatenate([self._bump(), blob])
        with pytest.raises(ms.ReconstructionError) as info:
            reconstruct_mesh(mesh, spacing=10.0, multi_loop="refuse", report=False)
        assert info.value.code == "CONTOUR_MULTI_LOOP" and "inserted by the lattice search" in str(info.value)
        rec = reconstruct_mesh(mesh, spacing=10.0, report=False)
        ev = [e for e in rec.stack.events if e.get("inserted")]
        assert ev and all(40.0 < e["height_mm"] < 50.0 and e["loops"] == 2 for e in ev)
        assert all(e["dropped_area_mm2"] == pytest.approx(np.pi * 4.0, rel=0.1) for e in ev if e["height_mm"] == 45.0)

    def test_a_fold_inserts_a_plane_in_the_gap_that_holds_it(self, monkeypatch):
        from myosolid._reconstruct import LatticeChoice, _fit_chosen
        from myosolid._solid import BSplineSolid
        mesh = self._bump()
        stack = slice_mesh(mesh, 10.0)
        heights = [float(h) for h in stack.heights]          # 0.5, 10, ..., 70, 79.5
        heights.insert(2, 15.0)           # uneven gaps: a fold at 9 mm is in 0.5-10, though nearer the 10-15 middle
        contours = list(stack.contours)
        contours.insert(2, max(loops_at(np.asarray(mesh.vertices), np.asarray(mesh.edges_unique),
                                        np.asarray(mesh.faces_unique_edges), 2, 15.0), key=len))
        real = BSplineSolid.jacobian_certificate
        calls = []

        def fake(self, *a, **k):
            cert = real(self, *a, **k)
            if not calls:
                calls.append(1)
                w = (9.0 - heights[0]) / (heights[-1] - heights[0])
                cert = dataclasses.replace(cert, status="folded", where=(1.0, 0.3, w))
            return cert
        monkeypatch.setattr(BSplineSolid, "jacobian_certificate", fake)
        choice = LatticeChoice(20, list(heights), contours, [], [], True)
        solid, _, _, _, cert, tries = _fit_chosen(mesh, ContourStack(contours, np.array(heights), 2, []), choice,
                                                  (2, 3, 3), lambda m: None)
        assert heights[:3] == [0.5, 10.0, 15.0]
        assert len(tries) == 1 and tries[0]["folded_at_mm"] == pytest.approx(9.0, abs=0.01)
        assert choice.inserted == [5.25] and cert.status == "positive"

    def test_kept_harmonic_maps_survive_an_added_contour(self):
        rng = np.random.default_rng(4)
        crescent = []
        for z in np.linspace(0.0, 50.0, 6):
            t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
            r = 10 + 5 * np.cos(t) + 0.1 * rng.standard_normal(200)
            x, y = r * np.cos(t), r * np.sin(t) * (0.5 + 0.45 * np.cos(t))
            crescent.append(np.stack([x - 6 * np.cos(t) ** 2, y, np.full_like(t, z)], -1))
        five = crescent[:2] + crescent[3:]
        cache: dict = {}
        a = ContourCVSF(five, ring_points=32, radial="harmonic", interior_points=16, harmonic_cache=cache)
        assert len(cache) == 5
        b = ContourCVSF(crescent, ring_points=32, radial="harmonic", interior_points=16, harmonic_cache=cache,
                        arc_of_v=a.arc_of_v)
        assert len(cache) == 6                     # one new map: the other rings did not change
        c = ContourCVSF(crescent, ring_points=32, radial="harmonic", interior_points=16, arc_of_v=a.arc_of_v)
        p = np.random.default_rng(0).random((300, 3))
        assert np.array_equal(b(p), c(p))
        assert not np.array_equal(a(p), b(p))

    def test_the_search_stops_at_the_size_limit_and_says_so(self, monkeypatch):
        import myosolid._reconstruct as rc
        z = np.linspace(0.0, 80.0, 321)
        r = 8.0 * np.sqrt(np.clip(1.0 - ((z - 40.0) / 40.0) ** 2, 0.002, None)) + 3.0 * np.exp(
            -0.5 * ((z - 45.0) / 1.5) ** 2)
        mesh = _revolved(z, r, ellipse=0.7)
        monkeypatch.setattr(rc, "MAX_CONTROL_POINTS", 5 * 20 * 12)
        rec = reconstruct_mesh(mesh, spacing=10.0, tolerance=0.05, n_surface=2000)
        lat = rec.report["parameters"]["lattice"]
        assert not lat["met_in_planes"] and not lat["met"]
        assert lat["stopped"].startswith("not met: more planes would pass 1200 control points")
        assert 5 * rec.solid.shape[1] * rec.solid.shape[2] <= 1200


class TestOrigin:
    def test_either_origin_gives_one_solid_run_the_other_way(self):
        """The fit runs from the high end down whichever end is the origin: a low origin gets the same solid with w
        (and v, to stay right-handed) reversed. Checked by evaluating both solids and CVSFs at mirrored parameters,
        on a twisted, tapering elliptic tube (each contour is aligned with the one before it)."""
        def ring(z):
            t, a = 2 * np.pi * np.arange(48) / 48, 0.02 * z          # the ellipse turns 0.02 rad a mm
            x, y = (9.0 - 0.05 * z) * np.cos(t), 5.0 * np.sin(t)
            return np.stack([x * np.cos(a) - y * np.sin(a), x * np.sin(a) + y * np.cos(a), np.full_like(t, z)], -1)

        mesh = capped_loft([ring(z) for z in np.arange(0.0, 81.0, 2.0)])
        low = reconstruct_mesh(mesh, spacing=10.0, origin="low")
        high = reconstruct_mesh(mesh, spacing=10.0, origin="high")
        assert low.solid.shape == high.solid.shape
        p = np.random.default_rng(3).uniform(0.0, 1.0, (4000, 3))
        q = np.stack([p[:, 0], (1.0 - p[:, 1]) % 1.0, 1.0 - p[:, 2]], -1)
        assert np.abs(low.solid.evaluate(p) - high.solid.evaluate(q)).max() <= 1e-9
        assert np.abs(low.cvsf(p) - high.cvsf(q)).max() <= 1e-9
        assert np.allclose(low.cvsf.direction, -np.asarray(high.cvsf.direction))
        # w = 0 is the origin asked for, both solids are right-handed and pass through their own samples
        ends = [s.evaluate(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))[:, 2] for s in (low.solid, high.solid)]
        assert ends[0][0] < ends[0][1] and ends[1][0] > ends[1][1]
        for rec in (low, high):
            assert rec.report["jacobian"]["status"] == "positive"
            assert rec.solid.jacobian_certificate().status == "positive"
            assert np.abs(rec.solid.evaluate(rec.fit.sample_parameters) - rec.samples).max() <= 1e-9
            heights = rec.stack.heights
            assert np.all(np.diff(heights) > 0) if rec is low else np.all(np.diff(heights) < 0)
        assert low.report["parameters"]["origin_end"] == "low" and high.report["parameters"]["origin_end"] == "high"
        assert (low.report["parameters"]["fit_start"], low.report["parameters"]["mirrored"]) == ("high", True)
        assert (high.report["parameters"]["fit_start"], high.report["parameters"]["mirrored"]) == ("high", False)
        # the mirrored CVSF's parts are the CVSF's own in the mirrored parameters
        assert isinstance(low.cvsf, ms.MirroredCVSF) and isinstance(high.cvsf, ContourCVSF)
        vw = p[:, 1:]
        assert np.abs(low.cvsf.lateral.evaluate(vw) - high.cvsf.lateral.evaluate(q[:, 1:])).max() <= 1e-9
        assert np.abs(low.cvsf.axis.evaluate(p[:, 2]) - high.cvsf.axis.evaluate(q[:, 2])).max() <= 1e-9
        for c in (low.cvsf, high.cvsf):    # the lateral surface passes through the rings at its v maxima and w_params
            lat = c.lateral
            on = lat.evaluate_grid(lat.bases[0].maxima(), c.w_params).transpose(1, 0, 2)
            assert np.abs(on - c.rings).max() <= 1e-9
        assert np.allclose(low.cvsf.arc_of_v(p[:, 1]), (1.0 - high.cvsf.arc_of_v(q[:, 1])) % 1.0)
        assert np.array_equal(np.sort(low.stack.heights), np.sort(high.stack.heights))
        # with a frame whose +z is inferior the fit runs from the proximal (low) end: the proximal origin is that
        # fit as it is, the distal one mirrored, and the two are one solid again
        frame = {"axes": {"x": "left", "y": "anterior", "z": "inferior"}, "handedness": "right"}
        prox = reconstruct_mesh(mesh, spacing=10.0, origin="proximal", frame=frame, report=False)
        dist = reconstruct_mesh(mesh, spacing=10.0, origin="distal", frame=frame, report=False)
        assert isinstance(prox.cvsf, ContourCVSF) and not isinstance(dist.cvsf, ContourCVSF)
        assert np.abs(prox.solid.evaluate(p) - dist.solid.evaluate(q)).max() <= 1e-9
        assert prox.solid.evaluate(np.zeros((1, 3)))[0, 2] < dist.solid.evaluate(np.zeros((1, 3)))[0, 2]


class TestRealData:
    @pytest.mark.parametrize("name", ["VHF soleus", "VHM soleus", "VHM medial gastrocnemius",
                                      "VHM tibialis anterior", "BodyParts3D soleus"])
    def test_accuracy_goals_from_10mm_contours(self, name, reconstructions):
        rec = reconstructions(name)
        rep = rec.report
        d = rep["surface_distance"]["both"]
        assert d["mean_mm"] <= 0.2 and d["p95_mm"] <= 0.6
        assert abs(rep["volume"]["relative_error"]) <= 0.005
        assert rep["mid_plane_areas"]["median_relative_error"] <= 0.01
        assert rep["jacobian"]["status"] == "positive"
        lat = rep["parameters"]["lattice"]
        assert lat["tolerance_mm"] == ms.DEFAULT_TOLERANCE_MM and lat["ring_points"] == rec.solid.shape[1]
        assert lat["planes"] == len(rec.stack.heights) == rec.solid.shape[2]     # one w function per contour
        assert set(lat["inserted_planes_mm"]) <= set(rec.stack.heights.tolist())
        # at least the accuracy of a quadratic loft with 32 points a ring through the same contours, built
        # by scipy here and measured by a separate distance routine (trimesh's)
        loft = loft_mesh(rec.stack.contours, rec.stack.heights, rec.stack.axis, n=32)
        solid_surface = rec.solid.boundary_mesh((4, 8 * rec.solid.shape[1], 8 * rec.solid.shape[2]))
        m_loft, p_loft = _two_sided(loft, rec.mesh)
        m_solid, p_solid = _two_sided(solid_surface, rec.mesh)
        assert m_solid <= m_loft and p_solid <= p_loft
        assert abs(m_solid - d["mean_mm"]) <= 0.1 * d["mean_mm"] + 0.005   # the report agrees with trimesh
        assert rep["sample_residual_relative"] <= 1e-9
        # the default validation proves det J > 0 of what the default reconstruction writes (within its budget)
        from myosolid import _validate as V
        nodes = int(np.prod([b.n_spans * 3 * b.degree for b in rec.solid.bases]))
        assert nodes <= V.CERTIFY_BUDGET, nodes
        # the volume goal against the source file read here, not against the report's (or the fit's) own mesh
        mesh_mm3 = _source_mesh_volume(MESHES[name])
        assert abs(rec.solid.volume() / mesh_mm3 - 1.0) <= 0.01
        assert rep["volume"]["solid_mm3"] == pytest.approx(rec.solid.volume(), rel=1e-12)
        assert rep["volume"]["mesh_mm3"] == pytest.approx(mesh_mm3, rel=1e-9)
        assert rep["volume"]["relative_error"] == pytest.approx(rec.solid.volume() / mesh_mm3 - 1.0, abs=1e-9)

    def test_readme_table_is_what_reconstruction_gives(self, reconstructions):
        """The README's reconstruction table against fresh reconstructions: lattice, planes, distances and volume
        from the report; the loft's figures and the equal-accuracy claim re-measured here with trimesh's
        distance routine (a second method), the solid at the claimed ring count on the same planes."""
        from myosolid._reconstruct import LatticeChoice, _fit_chosen

        text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
        table = text.split("| muscle | lattice | planes (inserted)", 1)[1].split("\n\n", 1)[0]
        rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in table.splitlines()[2:] if ln.startswith("|")]
        assert [r[0] for r in rows] == ["VHF soleus", "VHM soleus", "VHM medial gastrocnemius",
                                        "VHM tibialis anterior", "BodyParts3D soleus"]
        for name, lattice, planes, dist, vol, _time, loft, equal in rows:
            rec = reconstructions(name)
            rep = rec.report
            assert lattice == "x".join(map(str, rec.solid.shape))
            assert planes == f"{len(rec.stack.heights)} ({len(rep['parameters']['lattice']['inserted_planes_mm'])})"
            d = rep["surface_distance"]["both"]
            assert dist == f"{d['mean_mm']:.3f} / {d['p95_mm']:.3f}"
            assert vol == f"{100 * rep['volume']['relative_error']:+.2f} %"
            lm, lp = (float(x) for x in loft.split(" / "))
            mesh_loft = loft_mesh(rec.stack.contours, rec.stack.heights, rec.stack.axis, n=32)
            m_loft, p_loft = _two_sided(mesh_loft, rec.mesh)
            assert m_loft == pytest.approx(lm, rel=0.06) and p_loft == pytest.approx(lp, rel=0.06)
            claim, points = equal.split(" vs ")
            shell, rings_planes = claim.split(" ")
            n_v, planes_used = (int(x) for x in rings_planes.strip("()").split("x"))
            # fewer shell points than the loft has points, on every muscle
            assert int(points) == 32 * len(rec.stack.heights) and int(shell) == n_v * planes_used < int(points)
            choice = LatticeChoice(n_v, [float(h) for h in rec.stack.heights], list(rec.stack.contours), [], [], True)
            solid = _fit_chosen(rec.mesh, rec.stack, choice, rec.solid.degree, lambda m: None)[0]
            # the planes counted are the reconstruction's and any a fold repair of this lattice adds. A fold at
            # the edge of the certificate may need its repair plane under one machine's rounding and not under
            # another's, so the README's count (that of the machine that measured it) bounds this one
            assert len(choice.heights) == solid.shape[2] and len(rec.stack.heights) <= solid.shape[2] <= planes_used
            m_eq, p_eq = _two_sided(solid.boundary_mesh((4, 8 * n_v, 8 * solid.shape[2])), rec.mesh)
            # at least as close as the loft by this second measure too (3 % for its sampling noise)
            assert m_eq <= 1.03 * m_loft and p_eq <= 1.03 * p_loft

    def test_crescent_sections_take_the_harmonic_map(self, reconstructions):
        rec = reconstructions("VHM soleus")
        assert rec.cvsf.radial == "harmonic" and rec.report["parameters"]["radial"] == "harmonic"
        assert np.any(rec.cvsf.star_margins < 0)  # sections that no point sees whole
        linear = ContourCVSF(rec.stack.contours, ring_points=24, radial="linear")
        folded, _, _ = fit_solid(linear, shape=rec.solid.shape, degree=rec.solid.degree)
        assert folded.jacobian_certificate().status == "folded"  # the linear blend would fold there
        assert reconstructions("VHF soleus").cvsf.radial == "linear"

    def test_bodyparts3d_folds_at_the_rim_not_in_its_lateral_surface(self):
        """What the README says of the fold untangling clears. On the chosen lattice (no fold repair) and without
        untangling, det J <= 0 at u = 1, while every section of the lateral surface is a closed curve turning once
        (its tangent's angle, unwrapped, gains exactly 2 pi): the fault is the radial direction's, not the fitted
        surface's. det J from finite differences of positions here, not the solid's Jacobian."""
        from myosolid._contours import read_mesh, slice_mesh
        from myosolid._reconstruct import DEFAULT_DEGREE, _fit_chosen, choose_lattice

        mesh = read_mesh(MESHES["BodyParts3D soleus"])
        stack = slice_mesh(mesh, 10.0)
        choice = choose_lattice(mesh, stack, 0.3)
        solid, *_, cert, _ = _fit_chosen(mesh, stack, choice, DEFAULT_DEGREE, lambda m: None, repairs=0,
                                         untangle=False)
        assert cert.status == "folded" and cert.where[0] == 1.0
        v = np.linspace(0.0, 1.0, 4001)
        assert np.any(_section_det(solid, np.array([cert.where[0]]), v, cert.where[2]) < 0)   # the rim folds
        for w in np.linspace(0.0, 1.0, 41):
            ring = solid.evaluate(np.stack([np.ones_like(v), v, np.full_like(v, w)], -1))
            t = np.diff(ring[:, :2], axis=0)
            turn = np.diff(np.unwrap(np.arctan2(t[:, 1], t[:, 0]))).sum()
            assert turn == pytest.approx(2 * np.pi, abs=0.05)

    def test_bodyparts3d_is_untangled_and_refused_without(self, reconstructions):
        rec = reconstructions("BodyParts3D soleus")
        # every section turns one way: det of (x_u, x_v) by finite differences of positions (a second method
        # beside the certificate), at 121 w, 40 u and 1537 v
        u, v = np.linspace(0.025, 1.0, 40), np.linspace(0.0, 1.0, 1537)
        for w in np.linspace(0.0, 1.0, 121):
            assert _section_det(rec.solid, u, v, w).min() > 0, w
        moved = rec.report["parameters"]["untangled_sections"]
        # what the README says: more than 30 sections untangled, no sample moved by 5 mm or more
        assert len(moved) > 30 and all(m["jacobian_share_after"] > 0 for m in moved)
        assert any(m["jacobian_share_before"] < 0 for m in moved)
        assert all(0 < m["moved_mm"] < 5.0 for m in moved)
        assert rec.report["parameters"]["lattice"]["fold_repairs"] == []    # one fit round: no plane for a fold
        # a fixed lattice is untangled too: the one the catalogue uses folds as first fitted, and comes out
        # positive (sections by finite differences again) with its surface samples where they were
        # (origin high: the fit's own orientation, so that its CVSF is compared bit for bit, not mirrored)
        fixed = reconstruct_mesh(MESHES["BodyParts3D soleus"], spacing=10.0, shape=(5, 24, 29), report=False,
                                 origin="high")
        assert fixed.solid.shape == (5, 24, 29)
        plain, _, first = fit_solid(fixed.cvsf, shape=(5, 24, 29), degree=fixed.solid.degree, topology="cylinder")
        assert plain.jacobian_certificate().status == "folded"
        for w in np.linspace(0.0, 1.0, 121):     # w runs down (-z): a right-handed section turns the other way
            assert _section_det(fixed.solid, u, v, w).max() < 0, w
        grid, moved_grid = first.reshape(5, 24, 29, 3), fixed.samples.reshape(5, 24, 29, 3)
        assert np.array_equal(grid[[0, -1]], moved_grid[[0, -1]])          # the axis and the rim stay
        assert not np.array_equal(grid, moved_grid)
        with pytest.raises(ms.ReconstructionError) as info:
            reconstruct_mesh(MESHES["BodyParts3D soleus"], spacing=10.0, multi_loop="refuse", report=False)
        assert info.value.code == "CONTOUR_MULTI_LOOP"

    def test_cli_writes_a_valid_document_and_report(self, tmp_path, capsys):
        out, rep = tmp_path / "vhf.myosolid.json", tmp_path / "vhf.report.json"
        code = main(["reconstruct", str(MESHES["VHF soleus"]), "--spacing", "10", "-o", str(out), "--report",
                     str(rep), "--license", "CC-BY-4.0", "--side", "right", "--species", "Homo sapiens"])
        assert code == 0
        printed = capsys.readouterr().out
        assert "contours: 31 planes" in printed and "det J positive" in printed
        muscle = ms.load(out)
        rec = muscle.solids["whole"]
        assert rec.sample_parameters.shape == (rec.solid.n_control_points, 3)
        assert muscle.provenance["method"] == "contours" and muscle.provenance["license"] == "CC-BY-4.0"
        assert rec.fit_report["jacobian"]["status"] == "positive"
        # a solid that folds still after untangling is refused and nothing is written: a tube whose section
        # jumps sideways by 6 radii every 10 mm
        zigzag = zigzag_tube()
        zigzag.export(tmp_path / "zigzag.stl")
        bp = ["reconstruct", str(tmp_path / "zigzag.stl"), "--spacing", "10", "--shape", "4", "24", "6", "-o",
              str(tmp_path / "m.json")]
        assert main(bp) == 1
        assert "[RECONSTRUCT_FOLDED]" in capsys.readouterr().err and not (tmp_path / "m.json").exists()
