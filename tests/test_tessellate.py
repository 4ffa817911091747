"""Boundary meshes and incremental display through basis tables."""

import itertools

import numpy as np
import pytest
import trimesh
from oracles import random_solid

import myosolid as ms


def _solids():
    rng = np.random.default_rng(0)
    yield "box", ms.box((2.0, 3.0, 4.0), shape=(4, 5, 4))
    yield "cylinder", ms.cylinder(2.0, 6.0, shape=(4, 10, 6))
    yield "tube", ms.tube(1.0, 2.5, 6.0, shape=(4, 9, 5))
    yield "random box", random_solid(rng, shape=(5, 6, 7), degree=(3, 2, 3))
    yield "mirrored cylinder", ms.cylinder(2.0, 6.0).transformed(np.diag([1.0, -1.0, 1.0]))


class TestBoundaryMesh:
    @pytest.mark.parametrize("name,solid", list(_solids()))
    def test_closed_watertight_outward(self, name, solid):
        mesh = solid.boundary_mesh((6, 12, 10))
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume > 0  # outward winding
        assert mesh.area_faces.min() > 0  # no degenerate triangles
        merged = mesh.copy()
        merged.merge_vertices(digits_vertex=9)
        assert len(merged.vertices) == len(mesh.vertices)  # no duplicate seam or axis vertices
        assert mesh.euler_number == (0 if name == "tube" else 2)  # a tube is a solid torus

    @pytest.mark.parametrize("name,solid", list(_solids())[:3])
    def test_mesh_volume_converges_to_exact_volume(self, name, solid):
        exact = solid.volume()
        errs = [abs(solid.boundary_mesh(r).volume - exact) / exact for r in (8, 16, 32, 64)]
        assert errs[-1] < 2e-3
        assert all(b < a * 0.5 or b < 1e-13 for a, b in itertools.pairwise(errs))  # second order

    def test_vertices_lie_on_the_solid(self):
        s = ms.cylinder(2.0, 6.0, shape=(4, 10, 6))
        t = ms.BoundaryTessellation(s, 8)
        assert np.abs(t.positions - s.evaluate(t.params)).max() < 1e-12
        assert np.abs(t.basis_table.evaluate(s.control_points) - t.positions).max() < 1e-12

    def test_face_normals_agree_with_exact_normals(self):
        s = ms.cylinder(2.0, 6.0, shape=(4, 10, 6))
        mesh = s.boundary_mesh((4, 64, 32))
        tris = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
        c = tris.triangles_center
        side = np.abs(c[:, 2] - 3.0) < 2.5
        radial = c[side, :2] / np.linalg.norm(c[side, :2], axis=1, keepdims=True)
        assert np.all(np.einsum("nd,nd->n", tris.face_normals[side, :2], radial) > 0.95)

    def test_bad_resolution(self):
        with pytest.raises(ms.ParameterError, match=r"^resolution\b") as info:
            ms.cylinder().boundary_mesh(0)
        assert info.value.code == "PARAMETER_INVALID"
        with pytest.raises(ms.ParameterError, match=r"^resolution in v\b") as info:
            ms.cylinder().boundary_mesh((4, 2, 4))
        assert info.value.code == "PARAMETER_INVALID"


class TestIncrementalUpdate:
    def test_moving_a_control_point_updates_only_what_it_touches(self):
        s = ms.cylinder(20.0, 100.0, shape=(4, 12, 10))
        t = ms.BoundaryTessellation(s, (8, 64, 64))
        rng = np.random.default_rng(1)
        for _ in range(20):
            idx = (int(rng.integers(1, 4)), int(rng.integers(12)), int(rng.integers(10)))
            before = t.positions.copy()
            rows = t.move_control_point(idx, t.control_points[idx] + rng.normal(size=3))
            full = t.full_positions(t.control_points)
            assert np.abs(t.positions - full).max() < 1e-10
            changed = np.flatnonzero(np.any(before != t.positions, axis=1))
            assert set(changed) <= set(rows.tolist())
            assert len(rows) < 0.25 * len(t.positions)

    def test_reused_buffer(self):
        s = ms.cylinder(20.0, 100.0, shape=(4, 12, 10))
        t = ms.BoundaryTessellation(s, 8)
        stack = np.repeat(s.control_points[None], 3, axis=0)
        buf = t.batch_buffer(3)
        got = t.full_positions(stack, out=buf)
        assert np.shares_memory(got, buf) and np.abs(got[2] - t.positions).max() < 1e-12
        with pytest.raises(ms.ShapeError, match=r"^out\b") as info:
            t.full_positions(stack, out=t.batch_buffer(2))
        assert info.value.code == "SHAPE_INVALID"

    def test_batch_retessellation(self):
        s = ms.cylinder(20.0, 100.0, shape=(4, 12, 10))
        t = ms.BoundaryTessellation(s, 16)
        rng = np.random.default_rng(2)
        stack = s.control_points + rng.normal(size=(5, *s.control_points.shape))
        stack[:, 0] = stack[:, 0, :1]  # keep the axis collapsed
        batch = t.full_positions(stack)
        for b in range(5):
            assert np.abs(batch[b] - s.with_control_points(stack[b]).evaluate(t.params)).max() < 1e-10


class TestPointTable:
    """Kept basis tables at fixed parameters equal direct evaluation, on every structure they detect."""

    @pytest.mark.parametrize("structure", ["grid", "layers", "layers-swapped", "points"])
    def test_equals_direct_evaluation(self, structure):
        from myosolid._tessellate import PointTable
        rng = np.random.default_rng(4)
        s = ms.cylinder(10.0, 50.0, shape=(5, 9, 8), degree=(2, 3, 3))
        cp = s.control_points + rng.normal(scale=0.3, size=s.control_points.shape)
        cp[0] = cp[0, :1]
        s = s.with_control_points(cp)
        n0, n1, n2 = 40, 30, 3          # 1,200 points per layer of axis 2: large enough for the layered path
        if structure == "grid":
            u, v, w = rng.random(n2), rng.random(n0), rng.random(n1)
            p = np.stack(np.meshgrid(v, w, u, indexing="ij"), -1)[..., [2, 0, 1]]   # V on axis 0, W 1, U 2
        else:
            u = rng.random(n2)                                  # U: one value per layer (axis 2)
            v = rng.random((n0, n2))                            # V: along axis 0, per layer
            w = rng.random((n1, n2))                            # W: along axis 1, per layer
            if structure == "layers-swapped":
                v, w = rng.random((n1, n2)), rng.random((n0, n2))
                p = np.stack([np.broadcast_to(u, (n0, n1, n2)), np.broadcast_to(v[None], (n0, n1, n2)),
                              np.broadcast_to(w[:, None], (n0, n1, n2))], -1)
            else:
                p = np.stack([np.broadcast_to(u, (n0, n1, n2)), np.broadcast_to(v[:, None], (n0, n1, n2)),
                              np.broadcast_to(w[None], (n0, n1, n2))], -1)
            if structure == "points":
                p = p + rng.normal(scale=1e-3, size=p.shape) * 0.5
                p = np.clip(p, 0.0, 1.0)
        params = np.ascontiguousarray(p.reshape(-1, 3))
        table = PointTable(s, params, grid=(n0, n1, n2))
        assert table.structure == structure.split("-")[0]
        assert np.abs(table.evaluate(s.control_points) - s.evaluate(params)).max() < 1e-9
        # the same table serves any lattice on the bases
        other = s.control_points + 1.0
        assert np.abs(table.evaluate(other) - s.with_control_points(other).evaluate(params)).max() < 1e-9
