"""Exports, each read back by a real reader: trimesh, meshio, pyvista, febio-python, opensim, mujoco, OpenEXR, USD."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np
import pytest
import trimesh

import myosolid as ms
from myosolid import _export as E
from myosolid._volmesh import muscle_volume_mesh, volume_mesh
from myosolid.cli import main

ROOT = Path(__file__).resolve().parents[1]
NESTED = ROOT / "tests" / "conformance" / "valid" / "nested.myosolid.json"


@pytest.fixture(scope="module")
def muscle():
    return ms.load(NESTED)


def _lumpy():
    s = ms.cylinder(12.0, 90.0, shape=(4, 10, 6))
    cp = s.control_points + np.random.default_rng(0).normal(scale=0.3, size=s.control_points.shape)
    cp[0] = cp[0, :1]
    return s.with_control_points(cp)


class TestBoundary:
    @pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb"])
    def test_read_back_watertight_outward(self, muscle, tmp_path, ext):
        p = E.export_boundary(muscle, tmp_path / f"m.{ext}")
        loaded = trimesh.load(p, force="scene" if ext == "glb" else "mesh")
        meshes = list(loaded.geometry.values()) if isinstance(loaded, trimesh.Scene) else [loaded]
        if ext == "glb":
            assert len(meshes) == 2  # one part per solid (fibre group)
        if ext == "obj":
            text = p.read_text()
            assert "o whole" in text and "o inner" in text  # one named object per solid
            meshes = meshes[0].split(only_watertight=False)
            assert len(meshes) == 2
        for m in meshes:
            if ext in ("obj", "glb"):
                m.merge_vertices()
                assert m.is_watertight and m.volume > 0
        if ext in ("stl", "ply"):
            m = meshes[0]
            m.merge_vertices()
            exact = muscle["whole"].volume() + muscle["inner"].volume()
            assert m.volume == pytest.approx(exact, rel=0.02)


class TestVolumeMesh:
    @pytest.mark.parametrize("kind", ["hex", "tet"])
    def test_positive_cells_converging_volume_unit_fibres(self, kind):
        s = _lumpy()
        errs = []
        for r in (4, 8, 16):
            vm = volume_mesh(s, (r, 2 * r, r), kind=kind)
            vols = vm.cell_volumes()
            assert all(v.min() > 0 for v in vols.values())
            errs.append(abs(sum(v.sum() for v in vols.values()) - s.volume()) / s.volume())
        assert errs[2] < errs[1] < errs[0] and errs[2] < 0.01
        for t, f in vm.cell_data["fiber"].items():
            assert np.allclose(np.linalg.norm(f, axis=1), 1.0)
            assert np.allclose(np.einsum("nd,nd->n", f, vm.cell_data["cross_fiber"][t]), 0.0, atol=1e-12)
        # fibres agree with direct evaluation at the nodes
        d = s.jacobian(vm.point_data["uvw"])[:, :, 2]
        assert np.allclose(vm.point_data["fiber"], d / np.linalg.norm(d, axis=1, keepdims=True))
        assert np.all(vm.point_data["uvw"][vm.point_sets["origin"], 2] == 0.0)

    @pytest.mark.parametrize("kind", ["hex", "tet"])
    def test_meshio_and_pyvista_read_back(self, muscle, tmp_path, kind):
        import pyvista as pv
        vm = muscle_volume_mesh(muscle, (3, 12, 6), kind=kind)
        for ext in ("vtu", "msh", "inp"):
            p = E.export_volume(muscle, tmp_path / f"m.{ext}", resolution=(3, 12, 6), kind=kind)
            back = meshio.read(p)
            for t in vm.cells:  # element order (and each element's nodes) the same in every format
                got = np.concatenate([back.points[b.data] for b in back.cells if b.type == t])
                want = vm.points[vm.cells[t]]
                if ext == "msh":  # Gmsh: one block per fibre group, groups in order
                    order = np.argsort(vm.cell_data["fibre_group"][t], kind="stable")
                    want = want[order]
                assert np.allclose(got, want)
            if ext == "vtu":
                fib = np.concatenate(back.cell_data["fiber"])
                assert np.allclose(np.linalg.norm(fib, axis=1), 1.0)
                grid = pv.read(p)
                sizes = grid.compute_cell_sizes(length=False, area=False)["Volume"]
                assert sizes.min() > 0
                # equal for tetrahedra; VTK integrates non-planar hexahedra a little differently from 6 tets
                assert sizes.sum() == pytest.approx(sum(v.sum() for v in vm.cell_volumes().values()),
                                                    rel=1e-9 if kind == "tet" else 1e-4)
            if ext == "msh":
                assert {int(t) for a in back.cell_data["gmsh:physical"] for t in a} == {1, 2}
            side = json.loads((tmp_path / f"m.{ext}.json").read_text())
            assert side["units"] == "mm" and side["fibre_groups"] == ["anterior", "whole"]

    def test_mujoco_flexcomp_loads_the_gmsh_file(self, muscle, tmp_path):
        mujoco = pytest.importorskip("mujoco")
        # flexcomp reads one body whose nodes form one block: export one solid (one fibre group)
        p = E.export_volume(muscle, tmp_path / "m.msh", resolution=(3, 12, 6), kind="tet", solids=["whole"])
        xml = (f'<mujoco><worldbody><flexcomp name="muscle" type="gmsh" dim="3" file="{p}" '
               'scale="0.001 0.001 0.001"><edge equality="true"/></flexcomp></worldbody></mujoco>')
        m = mujoco.MjModel.from_xml_string(xml)
        vm = muscle_volume_mesh(muscle, (3, 12, 6), kind="tet", solids=["whole"])
        assert m.nflex == 1 and m.flex_elemnum[0] == len(vm.cells["tetra"])


class TestFEBio:
    def test_read_back_and_structure(self, muscle, tmp_path):
        from febio_python.feb import Feb
        p = E.export_febio(muscle, tmp_path / "m.feb", resolution=(3, 12, 6))
        feb = Feb(filepath=p)
        vm = muscle_volume_mesh(muscle, (3, 12, 6))
        nodes = feb.get_nodes()
        assert np.allclose(nodes[0].coordinates, vm.points, atol=1e-4)
        parts = {e.name: e for e in feb.get_elements()}
        assert set(parts) == {"anterior_hex8", "anterior_penta6", "whole_hex8", "whole_penta6"}
        assert sum(len(e.connectivity) for e in parts.values()) == sum(len(c) for c in vm.cells.values())
        sets = {s.name: s for s in feb.get_nodesets()}
        assert len(sets["origin"].ids) == len(vm.point_sets["origin"])
        assert {d.name for d in feb.get_mesh_domains()} == set(parts)
        assert {m.type for m in feb.get_materials()} == {"muscle material"}
        # mat_axis per element: a = fibre, d = cross-fibre, unit and orthogonal
        root = ET.parse(p).getroot()
        data = root.find("MeshData").findall("ElementData")
        assert {d.get("type") for d in data} == {"mat_axis"}
        for d in data:
            for e in d.findall("elem"):
                a = np.array(e.find("a").text.split(","), dtype=float)
                b = np.array(e.find("d").text.split(","), dtype=float)
                assert abs(np.linalg.norm(a) - 1) < 1e-12 and abs(a @ b) < 1e-12
        assert sum(len(d.findall("elem")) for d in data) == sum(len(c) for c in vm.cells.values())

    def test_golden_file(self, tmp_path):
        box = ms.box((10.0, 10.0, 20.0), shape=(2, 2, 2), degree=1)
        m = ms.Muscle(solids={"block": ms.SolidRecord("block", box, fibre_group="posterior")},
                      muscle={"name": "golden"}, frame={"description": "test"})
        p = E.export_febio(m, tmp_path / "g.feb", resolution=(1, 1, 2))
        golden = ROOT / "tests" / "data" / "golden_block.feb"
        assert p.read_text().replace(ms.__version__, "VERSION") == golden.read_text()


class TestOpenSim:
    def test_loads_equilibrates_and_reads_back(self, muscle, tmp_path):
        osim = pytest.importorskip("opensim")
        p = E.export_opensim(muscle, tmp_path / "m.osim", reference_mtu_length_m=0.3)
        arch = ms.architecture(muscle, n_fibres=1000)
        model = osim.Model(str(p))
        state = model.initSystem()
        model.equilibrateMuscles(state)
        model.realizePosition(state)
        got = {model.getMuscles().get(i).getName(): model.getMuscles().get(i)
               for i in range(model.getMuscles().getSize())}
        assert set(got) == {"synthetic_whole", "synthetic_anterior"}
        for g in ("whole", "anterior"):
            mu = got[f"synthetic_{g}"]
            a = arch["groups"][g]
            assert mu.getOptimalFiberLength() == pytest.approx(a["fibre_length_mm"]["mean"] / 1000, rel=1e-9)
            assert mu.getMaxIsometricForce() == pytest.approx(a["pcsa_mm2"]["with_pennation"] * 1e-6 * 0.6e6,
                                                              rel=1e-9)
            assert mu.getTendonSlackLength() == pytest.approx(0.3 - mu.getOptimalFiberLength() *
                                                              np.cos(mu.getPennationAngleAtOptimalFiberLength()))
            assert mu.getLength(state) > 0


class TestMuJoCo:
    def test_model_loads_with_the_same_numbers(self, muscle, tmp_path):
        mujoco = pytest.importorskip("mujoco")
        p = E.export_mujoco(muscle, tmp_path / "m.xml")
        m = mujoco.MjModel.from_xml_path(str(p))
        arch = ms.architecture(muscle, n_fibres=1000)
        assert m.ntendon == 2 and m.nu == 2
        names = [m.numeric(i).name for i in range(m.nnumeric)]
        i = names.index("synthetic_whole_optimal_fiber_length")
        assert m.numeric_data[i] == pytest.approx(arch["groups"]["whole"]["fibre_length_mm"]["mean"] / 1000)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        assert np.all(d.ten_length > 0)


class TestEXR:
    def test_bake_and_read_back(self, muscle, tmp_path):
        import OpenEXR
        p = E.export_exr(muscle, tmp_path / "m.exr", resolution=(5, 12, 7))
        with OpenEXR.File(str(p)) as f:
            hdr = dict(f.header())
            ch = {k: v for k, v in f.channels().items()}
        assert hdr["myosolid_grid"] == "5 12 7" and hdr["myosolid_units"] == "mm"
        s = muscle["whole"]
        u, v, w = np.linspace(0, 1, 5), np.arange(12) / 12, np.linspace(0, 1, 7)
        g = np.stack(np.meshgrid(u, v, w, indexing="ij"), -1)
        x = s.evaluate(g.reshape(-1, 3)).reshape(5, 12, 7, 3)
        px = ch["P.X"].pixels
        assert px.shape == (7 * 5, 12)
        for i, j, k in ((0, 0, 0), (4, 11, 6), (2, 5, 3)):
            assert px[k * 5 + i, j] == pytest.approx(x[i, j, k, 0], rel=1e-6)
        det = ch["J"].pixels
        axis_rows = det[0::5]  # rows y = k * n_u + 0: the axis, where det J vanishes
        assert np.allclose(axis_rows, 0.0, atol=1e-6 * det.max())
        assert np.delete(det, np.s_[0::5], axis=0).min() > 0


class TestUSDTetMesh:
    def test_tetmesh_with_primvars(self, muscle, tmp_path):
        from pxr import Usd, UsdGeom
        p = E.export_usd_tetmesh(muscle, tmp_path / "t.usda", resolution=(3, 12, 6))
        stage = Usd.Stage.Open(str(p))
        tm = UsdGeom.TetMesh(stage.GetPrimAtPath("/Muscle/whole"))
        assert tm and len(tm.GetTetVertexIndicesAttr().Get()) > 0
        pv = UsdGeom.PrimvarsAPI(tm)
        assert pv.GetPrimvar("fiber").GetInterpolation() == "uniform"
        assert len(pv.GetPrimvar("fiber").Get()) == len(tm.GetTetVertexIndicesAttr().Get())
        assert pv.GetPrimvar("fiberPoint").GetInterpolation() == "vertex"
        assert stage.GetPrimAtPath("/Muscle/whole_display").GetTypeName() == "Mesh"


class TestCli:
    @pytest.mark.parametrize("fmt,name", [("glb", "m.glb"), ("vtu", "m.vtu"), ("feb", "m.feb"), ("osim", "m.osim"),
                                          ("mjcf", "m.xml"), ("exr", "m.exr"), ("usd", "m.usda"),
                                          ("usd-tetmesh", "t.usdc")])
    def test_export_every_format(self, tmp_path, fmt, name, capsys):
        assert main(["export", str(NESTED), "--to", fmt, "-o", str(tmp_path / name)]) == 0
        assert (tmp_path / name).stat().st_size > 0
        assert "wrote" in capsys.readouterr().out

    def test_unknown_format_is_a_usage_error(self, tmp_path):
        with pytest.raises(SystemExit) as info:
            main(["export", str(NESTED), "--to", "dxf", "-o", str(tmp_path / "x")])
        assert info.value.code == 2
