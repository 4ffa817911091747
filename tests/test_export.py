"""Exports, run by their consumers: gmsh, CalculiX, FEBio's element conventions, OpenSim and MuJoCo forward
simulations, the Khronos glTF-Validator, meshio, pyvista, OpenEXR and USD.

Muscles: both catalogue entries (one body with fibre-group regions) and a fresh reconstruction (one solid),
as `make demo` makes it.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import meshio
import numpy as np
import pytest
import trimesh

import myosolid as ms
from myosolid import _export as E
from myosolid._elements import element_quality
from myosolid._volmesh import muscle_mesh, volume_mesh
from myosolid.cli import main

from . import solvers

ROOT = Path(__file__).resolve().parents[1]
NESTED = ROOT / "tests" / "conformance" / "valid" / "nested.myosolid.json"
CATALOGUE = {e: ROOT / "muscles" / e / f"{e}.myosolid.json"
             for e in ("vhf-right-soleus", "vhm-right-soleus", "bodyparts3d-right-soleus")}
SOURCE = ROOT / "muscles" / "sources" / "visible-human-du-soleus" / "VHF_Right_Muscle_Soleus_smooth.stl.xz"
FRAME = {"description": "Visible Human Female frame as released by the University of Denver (mm)",
         "axes": {"x": "right", "y": "anterior", "z": "superior"}, "handedness": "right"}


@pytest.fixture(scope="module")
def muscles():
    """The catalogue entries and a fresh reconstruction (one solid, no compartments) of the VHF soleus."""
    out = {e: ms.load(p) for e, p in CATALOGUE.items()}
    from myosolid._reconstruct import reconstruct_mesh, reconstruction_muscle
    rec = reconstruct_mesh(SOURCE, spacing=10.0, frame=FRAME, origin="proximal")
    out["fresh"] = reconstruction_muscle(rec, source_path=SOURCE, name="soleus", side="right", frame=FRAME,
                                         license="CC-BY-4.0", attribution="University of Denver; NLM Visible Human")
    return out


@pytest.fixture(scope="module")
def nested():
    return ms.load(NESTED)


def _cells(back: meshio.Mesh) -> dict:
    out: dict = {}
    for b in back.cells:
        if b.type in ("hexahedron", "wedge", "tetra"):
            out[b.type] = np.concatenate([out[b.type], b.data]) if b.type in out else b.data
    return out


# ---------------------------------------------------------------- conventions
class TestElementConventions:
    """Reference elements from each format's published convention, built by hand here."""

    # a unit cube and a unit right prism, positive in every format's own numbering
    HEX = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], float)
    PRISM_GMSH = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (0, 1, 1)], float)
    # VTK: the base 0-1-2 has its right-hand normal pointing away from the top 3-4-5
    PRISM_VTK = np.array([(0, 0, 0), (0, 1, 0), (1, 0, 0), (0, 0, 1), (0, 1, 1), (1, 0, 1)], float)
    TET = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], float)

    @pytest.mark.parametrize("fmt", ["vtk", "gmsh", "abaqus", "febio"])
    def test_unit_elements_are_positive_with_exact_volume(self, fmt):
        prism = self.PRISM_VTK if fmt == "vtk" else self.PRISM_GMSH
        for t, pts, vol in (("hexahedron", self.HEX, 1.0), ("wedge", prism, 0.5), ("tetra", self.TET, 1 / 6)):
            q = element_quality(pts, {t: np.arange(len(pts))[None]}, fmt)
            assert q.positive and q.volume == pytest.approx(vol, rel=1e-12)
            assert q.min_scaled_jacobian == pytest.approx(1.0)
            mirrored = element_quality(pts * [1, 1, -1], {t: np.arange(len(pts))[None]}, fmt)
            assert not mirrored.positive

    def test_vtk_and_gmsh_wedges_differ(self):
        assert not element_quality(self.PRISM_GMSH, {"wedge": np.arange(6)[None]}, "vtk").positive
        assert not element_quality(self.PRISM_VTK, {"wedge": np.arange(6)[None]}, "gmsh").positive

    def test_febio_penta6_shape_functions(self):
        """FEBio's FEPenta6 shape functions, as FEBio writes them, give a positive Jacobian on our wedges."""
        s = ms.cylinder(10.0, 40.0, shape=(4, 8, 4))
        vm = volume_mesh(s, (2, 8, 3))
        X = vm.points[E.in_format(vm.cells, "febio")["wedge"]]
        for r, t_, z in ((1 / 6, 1 / 6, -0.577), (2 / 3, 1 / 6, 0.577), (1 / 6, 2 / 3, 0.0)):
            dH = np.array([[-(1 - z), -(1 - z), -(1 - r - t_)], [1 - z, 0, -r], [0, 1 - z, -t_],
                           [-(1 + z), -(1 + z), 1 - r - t_], [1 + z, 0, r], [0, 1 + z, t_]]) * 0.5
            J = np.einsum("mnd,nk->mdk", X, dH)
            assert np.linalg.det(J).min() > 0

    @pytest.mark.parametrize("name", ["vhf-right-soleus", "vhm-right-soleus", "fresh"])
    def test_gmsh_opens_it_and_finds_no_nonpositive_jacobian(self, muscles, tmp_path, name):
        gmsh = solvers.gmsh()
        p = E.export_volume(muscles[name], tmp_path / "m.msh").path
        gmsh.initialize(["-noenv"])
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.open(str(p))
            types = gmsh.model.mesh.getElementTypes(3)
            assert len(types) > 0
            for et in types:
                pts, w = gmsh.model.mesh.getIntegrationPoints(et, "Gauss2")
                _, det, _ = gmsh.model.mesh.getJacobians(et, pts)
                assert np.min(det) > 0
            names = {gmsh.model.getPhysicalName(d, t) for d, t in gmsh.model.getPhysicalGroups()}
            assert {"origin", "insertion"} <= names and (name == "fresh" or "posterior" in names)
        finally:
            gmsh.finalize()


# ------------------------------------------------------- one body with regions
class TestWholeMuscleMesh:
    @pytest.mark.parametrize("name", ["vhf-right-soleus", "vhm-right-soleus", "fresh"])
    def test_one_positive_body_within_half_a_percent(self, muscles, name):
        m = muscles[name]
        vm, summary = muscle_mesh(m)
        root = "whole"
        assert vm.bodies == [root] and len(summary.bodies) == 1
        q = element_quality(vm.points, vm.cells, "gmsh")
        assert q.positive
        exact = m[root].volume()      # the divergence-theorem volume of the solid, not the mesh's
        assert abs(q.volume / exact - 1) <= 0.005
        if name != "fresh":           # compartments become regions; every contractile group has cells
            groups = set(g for g, n in summary.regions.items() if n)
            assert {"posterior", "anterior", "marginal"} <= groups
            # a region's cells carry the compartment's fibres: unit, and orthogonal to cross_fiber
            for t in vm.cells:
                f = vm.cell_data["fiber"][t]
                assert np.allclose(np.linalg.norm(f, axis=1), 1)
                assert np.allclose(np.einsum("nd,nd->n", f, vm.cell_data["cross_fiber"][t]), 0, atol=1e-9)
            # region volumes follow the compartments' exact volumes (cells are assigned by their centre)
            vols = vm.cell_volumes()
            for g in ("posterior", "anterior", "aponeurosis"):   # the thin septum too: a grid line at its radius
                gi = vm.groups.index(g)
                got = sum(vols[t][vm.cell_data["fibre_group"][t] == gi].sum() for t in vols)
                want = sum(m[i].volume() for i in m.fibre_groups()[g])
                assert got == pytest.approx(want, rel=0.1)

    def test_region_fibres_come_from_the_compartment(self, muscles):
        m = muscles["vhf-right-soleus"]
        vm, summary = muscle_mesh(m)
        u, v, w = vm.grids[0]                                  # cell boundaries along u, v, w
        ru, rv = len(u) - 1, len(v) - 1
        t = "hexahedron"
        sid = vm.cell_data["solid_id"][t]
        picks = [k for k in range(0, len(sid), 97) if vm.solids[sid[k]] != "whole"][:20]
        assert len(picks) >= 10
        for k in picks:
            g = int(vm.cell_data["grid_cell"][t][k])
            i, j, kk = g % ru, (g // ru) % rv, g // (ru * rv)
            centre = m["whole"].evaluate(np.array([[(u[i] + u[i + 1]) / 2, (v[j] + v[j + 1]) / 2,
                                                    (w[kk] + w[kk + 1]) / 2]]))
            comp = m[vm.solids[sid[k]]]
            p, inside = comp.invert(centre)
            assert inside[0]
            d = comp.jacobian(p)[0][:, 2]
            assert np.allclose(d / np.linalg.norm(d), vm.cell_data["fiber"][t][k], atol=1e-6)
            assert vm.groups[vm.cell_data["fibre_group"][t][k]] == m.solids[vm.solids[sid[k]]].fibre_group

    def test_too_few_cells_around_is_refused_before_work(self, nested):
        with pytest.raises(ms.ParameterError, match=r"^resolution\b.* direction v\b") as info:
            muscle_mesh(nested, (1, 1, 1))
        assert info.value.code == "PARAMETER_INVALID"

    def test_a_folded_solid_is_refused_naming_the_element(self):
        s = ms.box((10.0, 10.0, 20.0), shape=(2, 2, 3), degree=1)
        cp = s.control_points.copy()
        cp[:, :, 1, 2] = 25.0                 # the middle layer above the top one: w folds back
        m = ms.Muscle(solids={"b": ms.SolidRecord("b", s.with_control_points(cp))})
        with pytest.raises(ms.MyosolidError) as info:
            muscle_mesh(m, (2, 2, 2), max_cells=2000)
        assert info.value.code == "EXPORT_ELEMENT_INVERTED"
        assert "'b'" in str(info.value) and "grid cell" in str(info.value)


@pytest.fixture(scope="module")
def msh(muscles, tmp_path_factory):
    """The BodyParts3D soleus exported at the default tolerance (Gmsh) and its export result."""
    path = tmp_path_factory.mktemp("graded") / "m.msh"
    return E.export_volume(muscles["bodyparts3d-right-soleus"], path), path


class TestGradedMesh:
    """The BodyParts3D soleus: linear elements on uniform grids invert at its hooked proximal tip and at the spike of
    its crescent sections, so the exporter bisects the grid there (its README says so)."""

    def test_uniform_grids_invert_it(self, muscles):
        whole = muscles["bodyparts3d-right-soleus"]["whole"]
        for r in [(4, 24, 16), (9, 54, 36), (12, 72, 48)]:
            vm = volume_mesh(whole, r)
            assert not element_quality(vm.points, vm.cells, "gmsh").positive, r

    def test_gmsh_finds_every_jacobian_positive_and_the_volume(self, muscles, msh):
        gmsh = solvers.gmsh()
        gmsh.initialize(["-noenv"])
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.open(str(msh[1]))
            volume = 0.0
            for et in gmsh.model.mesh.getElementTypes(3):
                pts, w = gmsh.model.mesh.getIntegrationPoints(et, "Gauss2")
                _, det, _ = gmsh.model.mesh.getJacobians(et, pts)
                det = np.asarray(det).reshape(-1, len(w))
                assert det.min() > 0
                volume += float((det @ np.asarray(w)).sum())          # gmsh's own integral of det J
        finally:
            gmsh.finalize()
        assert abs(volume / muscles["bodyparts3d-right-soleus"]["whole"].volume() - 1) <= 0.005

    def test_the_added_lines_are_counted_and_the_grid_is_in_the_sidecar(self, msh):
        res, path = msh
        side = json.loads(path.with_name(path.name + ".json").read_text())
        body = side["mesh"]["bodies"][0]
        assert min(body["graded_lines"][:2]) > 0 and body["refined"]
        grid = side["grid_lines"]["whole"]
        u, v, w = (np.asarray(grid[a]) for a in "uvw")
        assert [len(u) - 1, len(v) - 1, len(w) - 1] == body["resolution"]     # v closes at 1
        assert u[0] == v[0] == w[0] == 0.0 and u[-1] == v[-1] == w[-1] == 1.0
        assert np.all(np.diff(u) > 0) and np.all(np.diff(v) > 0) and np.all(np.diff(w) > 0)
        assert np.ptp(np.diff(u)) > 1e-6 and np.ptp(np.diff(v)) > 1e-6        # not uniform: graded
        assert any(f"graded: {', '.join(map(str, body['graded_lines']))} grid lines" in line for line in res.summary)
        worst = [line for line in res.summary if line.startswith("warning: the worst element")]
        assert len(worst) == 1 and "(u, v, w) = (" in worst[0] and "--kind hex" not in worst[0]   # it is hex

    def test_its_tetrahedra_are_refused_as_its_readme_says(self, muscles, tmp_path):
        """The six-way split of its sheared tip cells inverts within the cell budget: refused, pointing to the
        hexahedra, nothing written; this fails once tetrahedra work, so that the README is corrected."""
        with pytest.raises(ms.MyosolidError, match=r"--kind hex") as info:
            E.export_volume(muscles["bodyparts3d-right-soleus"], tmp_path / "t.vtu", kind="tet")
        assert info.value.code == "EXPORT_ELEMENT_INVERTED"
        assert list(tmp_path.iterdir()) == []
        readme = (ROOT / "muscles" / "bodyparts3d-right-soleus" / "README.md").read_text()
        assert "**Not yet: tetrahedra**" in readme

    def test_a_coarser_tolerance_gives_a_lighter_mesh(self, muscles, msh):
        m = muscles["bodyparts3d-right-soleus"]
        vm, summary = muscle_mesh(m, tol=0.02)
        q = element_quality(vm.points, vm.cells, "gmsh")
        assert q.positive and abs(q.volume / m["whole"].volume() - 1) <= 0.02
        assert summary.bodies[0]["cells"] < msh[0].details["bodies"][0]["cells"] / 4

    def test_readme_says_volumetric_meshes_are_graded(self):
        readme = (ROOT / "muscles" / "bodyparts3d-right-soleus" / "README.md").read_text()
        assert "Volumetric meshes are graded" in readme and "EXPORT_VOLUME_UNRESOLVED" not in readme

    def test_bisection_adds_the_middles_of_the_named_intervals(self):
        from myosolid._volmesh import _bisected
        assert np.allclose(_bisected(np.array([0, 0.25, 0.5, 1.0]), [0, 2, 2], False), [0, 0.125, 0.25, 0.5, 0.75, 1])
        assert np.allclose(_bisected(np.array([0, 0.5]), [1], True), [0, 0.5, 0.75])   # periodic: wraps to 1

    def test_any_real_number_is_a_tolerance_and_options_of_other_formats_are_refused(self, nested, tmp_path):
        vm, summary = muscle_mesh(nested, tol=np.float32(0.02))
        assert element_quality(vm.points, vm.cells, "gmsh").positive
        with pytest.raises(ms.ParameterError, match=r"^volume_tolerance: does not apply to glb") as info:
            E.export(nested, "glb", tmp_path / "m.glb", volume_tolerance=0.02)
        assert info.value.code == "PARAMETER_INVALID" and list(tmp_path.iterdir()) == []

    @pytest.mark.parametrize("u", [[0.0, 0.6, 0.4, 1.0], [0.1, 0.5, 1.0], [0.0, 0.5, 0.9], [0.0, 0.5, 1.5]])
    def test_grids_must_increase_from_0_to_1(self, nested, u):
        whole = nested["whole"]
        v = np.arange(6) / 6 if whole.periodic[1] else np.linspace(0, 1, 4)
        assert volume_mesh(whole, grids=[[0.0, 0.5, 1.0], v, [0.0, 0.5, 1.0]]).cells    # a valid grid meshes
        with pytest.raises(ms.ParameterError, match=r"^grids: the nodes along u\b"):
            volume_mesh(whole, grids=[u, v, [0.0, 0.5, 1.0]])

    @pytest.mark.parametrize("tol", [0.0, -0.01, 0.2, float("nan"), True])
    def test_a_volume_tolerance_out_of_range_is_refused_before_work(self, nested, tol):
        with pytest.raises(ms.ParameterError, match=r"^volume tolerance\b") as info:
            muscle_mesh(nested, tol=tol)
        assert info.value.code == "PARAMETER_INVALID"


# --------------------------------------------------------------- FE formats
class TestFEFormats:
    @pytest.mark.parametrize("ext,fmt", [("vtu", "vtk"), ("msh", "gmsh"), ("inp", "abaqus")])
    def test_read_back_in_the_formats_own_convention(self, muscles, tmp_path, ext, fmt):
        m = muscles["vhf-right-soleus"]
        res = E.export_volume(m, tmp_path / f"m.{ext}")
        back = meshio.read(res.path, file_format={"vtk": "vtu", "gmsh": "gmsh", "abaqus": "abaqus"}[fmt])
        q = element_quality(back.points, _cells(back), fmt)
        assert q.positive
        assert abs(q.volume / m["whole"].volume() - 1) <= 0.005
        side = json.loads((tmp_path / f"m.{ext}.json").read_text())
        assert side["bodies"] == ["whole"] and side["node_order"] == fmt and side["units"] == "mm"
        assert any("min scaled Jacobian" in line for line in res.summary)
        if fmt == "gmsh":
            names = set(back.field_data)
            assert {"posterior", "anterior", "marginal", "origin", "insertion"} <= names
        if fmt == "vtk":
            import pyvista as pv
            grid = pv.read(res.path)
            sizes = grid.compute_cell_sizes(length=False, area=False)["Volume"]
            assert sizes.min() > 0

    def test_tetrahedra_too(self, muscles, tmp_path):
        m = muscles["vhm-right-soleus"]
        res = E.export_volume(m, tmp_path / "m.vtu", kind="tet")
        back = meshio.read(res.path)
        q = element_quality(back.points, _cells(back), "vtk")
        assert q.positive and abs(q.volume / m["whole"].volume() - 1) <= 0.005

    def test_abaqus_numbers_sets_and_orientations(self, muscles, tmp_path):
        p = E.export_volume(muscles["vhf-right-soleus"], tmp_path / "m.inp").path
        text = p.read_text()
        types = set(re.findall(r"\*ELEMENT, TYPE=(\w+)", text))
        assert types == {"C3D8", "C3D6"}                      # one family, no hybrid elements
        for line in text.splitlines():
            if line and line[0].isdigit():
                assert all(len(f.strip()) <= 20 for f in line.split(","))
        for s in ("ELSET=POSTERIOR", "ELSET=ANTERIOR", "ELSET=MARGINAL", "NSET=ORIGIN", "NSET=INSERTION",
                  "*ORIENTATION", "*DISTRIBUTION", "ORIENTATION=FIBRE"):
            assert s in text

    # the BodyParts3D soleus at 2 %: its 0.5 % mesh (about 65,000 graded hexahedra) solves too, in minutes
    @pytest.mark.parametrize("name,tol", [("vhf-right-soleus", 0.005), ("vhm-right-soleus", 0.005), ("fresh", 0.005),
                                          ("bodyparts3d-right-soleus", 0.02)])
    def test_calculix_solves_a_pull_on_the_insertion(self, muscles, tmp_path, name, tol):
        exe = solvers.ccx()
        m = muscles[name]
        E.export_volume(m, tmp_path / "muscle.inp", volume_tolerance=tol)
        from myosolid._fibres import line_of_action
        line = line_of_action([m["whole"]])
        n = len(re.findall(r"^\d+", (tmp_path / "muscle.inp").read_text().split("*NSET, NSET=INSERTION")[1]
                           .split("*")[0], flags=re.M))
        deck = ["*INCLUDE, INPUT=muscle.inp", "*BOUNDARY", "ORIGIN, 1, 3, 0.", "*STEP", "*STATIC", "*CLOAD"]
        per = 10.0 / max(n, 1)                                 # 10 N in all along the line of action
        deck += [f"INSERTION, {a + 1}, {per * line[a]:.9g}" for a in range(3)]
        deck += ["*NODE PRINT, NSET=INSERTION", "U", "*END STEP", ""]
        (tmp_path / "job.inp").write_text("\n".join(deck))
        out = subprocess.run([exe, "-i", "job"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0 and "Job finished" in out.stdout and "*ERROR" not in out.stdout, out.stdout[-2000:]
        # the only card CalculiX skips is Abaqus's *DISTRIBUTION TABLE (CalculiX needs no table)
        warned = re.findall(r"\*WARNING.*\n.*\n\s*(.*)", out.stdout)
        assert all("COORD3D" in w for w in warned), warned
        dat = (tmp_path / "job.dat").read_text()
        u = np.array([[float(x) for x in ln.split()[1:4]] for ln in dat.splitlines()
                      if re.match(r"^\s+\d+\s+[-\d.E+]+\s+[-\d.E+]+\s+[-\d.E+]+\s*$", ln)])
        assert len(u) and np.all(np.isfinite(u))
        assert (u @ line).mean() > 0                            # the insertion moves the way it is pulled


class TestFEBio:
    @pytest.mark.parametrize("name,tol", [("vhf-right-soleus", 0.005), ("fresh", 0.005),
                                          ("bodyparts3d-right-soleus", 0.02)])
    def test_febio_conventions_and_axes(self, muscles, tmp_path, name, tol):
        from febio_python.feb import Feb
        m = muscles[name]
        res = E.export_febio(m, tmp_path / "m.feb", volume_tolerance=tol)
        pts, cells, axes = E.read_febio_mesh(res.path)
        q = element_quality(pts, cells, "febio")
        assert q.positive and abs(q.volume / m["whole"].volume() - 1) <= tol
        for a, d in axes.values():
            assert np.allclose(np.linalg.norm(a, axis=1), 1, atol=1e-12)
            assert np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
            assert np.allclose(np.einsum("nd,nd->n", a, d), 0, atol=1e-12)
        feb = Feb(filepath=res.path)
        parts = {e.name for e in feb.get_elements()}
        assert {d.name for d in feb.get_mesh_domains()} == parts
        assert {s.name for s in feb.get_nodesets()} == {"origin", "insertion"}
        if name != "fresh":
            assert {"posterior_hex8", "anterior_hex8", "marginal_hex8"} <= parts


# ---------------------------------------------------------------- boundaries
class TestBoundary:
    @pytest.mark.parametrize("ext", ["obj", "stl", "ply"])
    def test_the_whole_muscle_by_default(self, muscles, tmp_path, ext):
        m = muscles["vhm-right-soleus"]
        p = E.export_boundary(m, tmp_path / f"m.{ext}").path
        mesh = trimesh.load(p, force="mesh")
        mesh.merge_vertices()
        assert mesh.is_watertight
        assert mesh.volume == pytest.approx(m["whole"].volume(), rel=0.01)   # not the sum of all solids

    def test_solids_as_separate_bodies(self, nested, tmp_path):
        res = E.export_boundary(nested, tmp_path / "m.obj", solids=["whole", "inner"])
        assert "separate bodies" in res.summary[0]
        text = res.path.read_text()
        assert "o whole" in text and "o inner" in text

    @pytest.mark.parametrize("name", ["vhf-right-soleus", "fresh"])
    def test_glb_follows_gltf(self, muscles, tmp_path, name):
        m = muscles[name]
        p = E.export_boundary(m, tmp_path / "m.glb").path
        report = solvers.gltf_validate(p)
        assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]
        scene = trimesh.load(p, force="scene")
        (g,) = scene.geometry.values()
        size = g.bounds[1] - g.bounds[0]
        assert 0.1 < size.max() < 0.6                         # metres: a soleus is ~30 cm long
        # +Y superior: the origin (proximal) end is above the insertion end
        from myosolid._fibres import face_centroid_area
        c0 = face_centroid_area(m["whole"], 0.0)[0]
        c1 = face_centroid_area(m["whole"], 1.0)[0]
        R, how = E.gltf_rotation(m.frame, "right")
        assert how == "declared" and (R @ c0)[1] > (R @ c1)[1]
        assert abs(np.linalg.det(R) - 1) < 1e-12
        assert g.vertex_normals.shape == g.vertices.shape
        raw = json.loads(p.read_bytes()[20:20 + int.from_bytes(p.read_bytes()[12:16], "little")])
        assert "NORMAL" in raw["meshes"][0]["primitives"][0]["attributes"]
        assert [mt["name"] for mt in raw["materials"]] == ["whole"]

    def test_glb_normals_are_the_surface_normals(self, tmp_path):
        """On a cylinder (radius 10, length 40, its axis along z) the GLB's vertex normals are the analytic
        ones, read back in glTF's frame: radial on the lateral surface, along the axis at the caps' centres
        (where the tessellation's triangles are slivers round one vertex)."""
        m = ms.Muscle(solids={"c": ms.SolidRecord("c", ms.cylinder(10.0, 40.0, shape=(4, 12, 6)))})
        p = E.export_boundary(m, tmp_path / "c.glb", resolution=(4, 64, 32)).path
        (g,) = trimesh.load(p, force="scene", process=False).geometry.values()
        R, _ = E.gltf_rotation(m.frame, None)
        x = g.vertices / 1e-3 @ R                       # back in the document's frame (mm)
        n = np.asarray(g.vertex_normals) @ R
        r = np.hypot(x[:, 0], x[:, 1])
        z = x[:, 2] - x[:, 2].min()
        lateral = (np.abs(r - 10.0) < 1e-3) & (z > 2.0) & (z < 38.0)
        radial = np.c_[x[lateral, :2] / r[lateral, None], np.zeros(lateral.sum())]
        assert lateral.sum() > 500 and np.abs(n[lateral] - radial).max() < 0.01
        for cap, sign in ((z < 1e-3, -1.0), (z > 40.0 - 1e-3, 1.0)):     # float32 metres: 1e-3 mm apart
            centre = cap & (r < 1e-3)
            assert centre.sum() == 1 and np.abs(n[centre] - [0, 0, sign]).max() < 1e-5

    def test_glb_one_material_per_group(self, muscles, tmp_path):
        m = muscles["vhf-right-soleus"]
        comps = [i for i in m.solids if i != "whole"]
        p = E.export_boundary(m, tmp_path / "m.glb", solids=comps, resolution=(2, 16, 16)).path
        report = solvers.gltf_validate(p)
        assert report["errors"] == 0 and report["warnings"] == 0, report["messages"]
        raw = json.loads(p.read_bytes()[20:20 + int.from_bytes(p.read_bytes()[12:16], "little")])
        assert sorted(mt["name"] for mt in raw["materials"]) == sorted({m.solids[i].fibre_group for i in comps})


# ---------------------------------------------------------------- simulators
def _osim_run(osim, path, excitation, t_end=0.3):
    model = osim.Model(str(path))
    ctrl = osim.PrescribedController()
    muscles = model.getMuscles()
    for i in range(muscles.getSize()):
        ctrl.addActuator(muscles.get(i))
        ctrl.prescribeControlForActuator(muscles.get(i).getName(), osim.Constant(float(excitation)))
    model.addController(ctrl)
    model.finalizeConnections()
    state = model.initSystem()
    for i in range(muscles.getSize()):
        muscles.get(i).setActivation(state, excitation)
    model.equilibrateMuscles(state)
    q = model.getCoordinateSet().get("ankle_angle")
    mu = model.getMuscles().get(0)
    q0, l0 = q.getValue(state), mu.getLength(state)
    manager = osim.Manager(model)
    state.setTime(0.0)
    manager.initialize(state)
    state = manager.integrate(t_end)
    model.realizePosition(state)
    return q0, q.getValue(state), l0, mu.getLength(state)


class TestOpenSim:
    @pytest.mark.parametrize("name", ["vhf-right-soleus", "vhm-right-soleus", "bodyparts3d-right-soleus", "fresh"])
    def test_excitation_moves_the_ankle(self, muscles, tmp_path, name):
        osim = solvers.module("opensim")
        m = muscles[name]
        res = E.export(m, "osim", tmp_path / "m.osim")
        model = osim.Model(str(res.path))
        model.initSystem()
        names = {model.getMuscles().get(i).getName() for i in range(model.getMuscles().getSize())}
        want = {"soleus_whole"} if name == "fresh" else {"soleus_posterior", "soleus_anterior", "soleus_marginal"}
        assert names == want                                  # per group or whole, never both
        assert model.getBodySet().contains("foot") and model.getJointSet().contains("ankle")
        arch = ms.architecture(m, n_fibres=1000)
        for i in range(model.getMuscles().getSize()):
            mu = osim.Millard2012EquilibriumMuscle.safeDownCast(model.getMuscles().get(i))
            g = mu.getName().split("_", 1)[1]
            a = arch["solids"]["whole"] if g == "whole" else arch["groups"][g]
            assert mu.getMaxIsometricForce() == pytest.approx(a["pcsa_mm2"]["volume_over_length"] * 0.6, rel=1e-9)
            assert mu.getOptimalFiberLength() == pytest.approx(a["fibre_length_mm"]["mean"] / 1000, rel=1e-9)
            assert 0 < mu.getPennationAngleAtOptimalFiberLength() < np.pi / 2
        # at the neutral pose, fully active, every compartment pulls: no slack tendon
        state = model.initSystem()
        for i in range(model.getMuscles().getSize()):
            model.getMuscles().get(i).setActivation(state, 1.0)
        model.equilibrateMuscles(state)
        model.realizeDynamics(state)
        for i in range(model.getMuscles().getSize()):
            mu = model.getMuscles().get(i)
            assert mu.getTendonForce(state) > 0.3 * mu.getMaxIsometricForce()
        for a in res.details["actuators"]:      # each path runs down the belly: no segment doubles back
            d = np.diff(np.array([*a["shank_points_m"]]), axis=0)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            assert np.all(np.einsum("nd,nd->n", d[1:], d[:-1]) > 0.9)
        q0, q1, l0, l1 = _osim_run(osim, res.path, 1.0)
        r0, r1, _, _ = _osim_run(osim, res.path, 0.0)
        assert l1 < l0 - 0.005                                # the muscle shortens by more than 5 mm
        assert abs(q1 - q0) > 0.1 and abs(q1 - q0) > 5 * abs(r1 - r0)

    def test_one_actuator_for_the_whole_muscle_lumps_the_groups(self, muscles, tmp_path):
        solvers.module("opensim")
        m = muscles["vhf-right-soleus"]
        groups = E.export(m, "osim", tmp_path / "g.osim").details["actuators"]
        (whole,) = E.export(m, "osim", tmp_path / "w.osim", actuators="whole").details["actuators"]
        f = np.array([a["max_force_N"] for a in groups])
        assert whole["max_force_N"] == pytest.approx(f.sum(), rel=1e-12)
        lo = min(a["optimal_fibre_length_m"] for a in groups)
        hi = max(a["optimal_fibre_length_m"] for a in groups)
        assert lo <= whole["optimal_fibre_length_m"] <= hi        # not the solid's 30 cm long w-lines

    def test_into_an_existing_model(self, muscles, tmp_path):
        osim = solvers.module("opensim")
        m = muscles["vhf-right-soleus"]
        # someone else's model: a tibia welded to ground, a calcaneus on a pin, built here with the API
        base = osim.Model()
        tib = osim.Body("tibia", 3.0, osim.Vec3(0), osim.Inertia(0.04, 0.04, 0.003))
        calc = osim.Body("calcn", 1.0, osim.Vec3(0), osim.Inertia(0.006, 0.002, 0.006))
        base.addBody(tib)
        base.addBody(calc)
        base.addJoint(osim.WeldJoint("w", base.getGround(), osim.Vec3(0), osim.Vec3(0), tib, osim.Vec3(0),
                                     osim.Vec3(0)))
        pin = osim.PinJoint("ankle", tib, osim.Vec3(0.57, 0.42, 0.12), osim.Vec3(0, 1.5707963, 0), calc,
                            osim.Vec3(0), osim.Vec3(0, 1.5707963, 0))
        pin.upd_coordinates(0).setName("ankle_angle")
        base.addJoint(pin)
        base.finalizeConnections()
        base.initSystem()
        base.printToXML(str(tmp_path / "base.osim"))
        res = E.export(m, "osim", tmp_path / "with.osim", into=tmp_path / "base.osim", origin_body="tibia",
                       insertion_body="calcn")
        model = osim.Model(str(res.path))
        model.initSystem()
        assert model.getBodySet().contains("tibia") and model.getMuscles().getSize() == 3
        mu = model.getMuscles().get(0)
        pps = mu.getGeometryPath().getPathPointSet()
        assert pps.get(0).getParentFrame().getName() == "tibia"
        assert pps.get(pps.getSize() - 1).getParentFrame().getName() == "calcn"
        with pytest.raises(ms.MyosolidError):
            E.export(m, "osim", tmp_path / "bad.osim", into=tmp_path / "base.osim", origin_body="femur")
        assert not (tmp_path / "bad.osim").exists()

    def test_mtu_length_in_metres_or_a_clear_error(self, muscles, tmp_path, capsys):
        solvers.module("opensim")
        doc = CATALOGUE["vhm-right-soleus"]
        assert main(["export", str(doc), "--to", "osim", "-o", str(tmp_path / "a.osim"), "--mtu-length", "40"]) == 1
        err = capsys.readouterr().err
        assert "EXPORT_MTU_LENGTH" in err and "centimetres: try 0.4" in err
        assert main(["export", str(doc), "--to", "osim", "-o", str(tmp_path / "a.osim"), "--mtu-length", "320"]) == 1
        assert "millimetres (0.32 m), but that is shorter than the belly" in capsys.readouterr().err
        assert not (tmp_path / "a.osim").exists()
        assert main(["export", str(doc), "--to", "osim", "-o", str(tmp_path / "c.osim"), "--mtu-length", "1.5"]) == 1
        assert "try" not in capsys.readouterr().err               # no conversion lands in range: no guess
        assert main(["export", str(doc), "--to", "osim", "-o", str(tmp_path / "b.osim"), "--mtu-length", "0.4"]) == 0


class TestMuJoCo:
    @pytest.mark.parametrize("name", ["vhf-right-soleus", "vhm-right-soleus", "bodyparts3d-right-soleus", "fresh"])
    def test_full_control_moves_the_joint(self, muscles, tmp_path, name):
        mujoco = solvers.module("mujoco")
        res = E.export(muscles[name], "mjcf", tmp_path / "m.xml")
        model = mujoco.MjModel.from_xml_path(str(res.path))
        assert model.nu == (1 if name == "fresh" else 3) and model.njnt == 1
        assert np.all(model.actuator_gainprm[:, 2] > 0) and np.all(model.actuator_biasprm[:, 2] > 0)
        runs = {}
        for ctrl in (0.0, 1.0):
            d = mujoco.MjData(model)
            mujoco.mj_forward(model, d)
            q0, l0 = d.qpos[0], d.ten_length.copy()
            d.ctrl[:] = ctrl
            for _ in range(500):
                mujoco.mj_step(model, d)
            runs[ctrl] = (q0, d.qpos[0], l0, d.ten_length.copy())
        q0, q1, l0, l1 = runs[1.0]
        assert np.all(l1 < l0 - 0.005) and abs(q1 - q0) > 0.1
        assert abs(runs[0.0][1] - runs[0.0][0]) < 1e-6


# ---------------------------------------------------------- images and USD
class TestEXR:
    def test_one_part_per_body(self, nested, tmp_path):
        import OpenEXR
        p = E.export_exr(nested, tmp_path / "m.exr", resolution=(5, 12, 7), solids=["whole", "inner"]).path
        with OpenEXR.File(str(p)) as f:
            parts = f.parts
            assert [pt.name() for pt in parts] == ["whole", "inner"]
            hdr = dict(parts[0].header)
            px = parts[0].channels["P.X"].pixels
            det = parts[0].channels["J"].pixels
        assert hdr["myosolid_grid"] == "5 12 7" and hdr["myosolid_units"] == "mm"
        s = nested["whole"]
        u, v, w = np.linspace(0, 1, 5), np.arange(12) / 12, np.linspace(0, 1, 7)
        g = np.stack(np.meshgrid(u, v, w, indexing="ij"), -1)
        x = s.evaluate(g.reshape(-1, 3)).reshape(5, 12, 7, 3)
        assert px.shape == (7 * 5, 12)
        for i, j, k in ((0, 0, 0), (4, 11, 6), (2, 5, 3)):
            assert px[k * 5 + i, j] == pytest.approx(x[i, j, k, 0], rel=1e-6)
        assert np.allclose(det[0::5], 0.0, atol=1e-6 * det.max())   # the axis, where det J vanishes
        assert np.delete(det, np.s_[0::5], axis=0).min() > 0

    def test_the_root_by_default(self, nested, tmp_path):
        import OpenEXR
        p = E.export_exr(nested, tmp_path / "m.exr").path
        with OpenEXR.File(str(p)) as f:
            assert [pt.name() for pt in f.parts] == ["whole"]


class TestUSDTetMesh:
    def test_one_tetmesh_with_group_subsets(self, muscles, tmp_path):
        from pxr import Usd, UsdGeom
        m = muscles["vhf-right-soleus"]
        p = E.export_usd_tetmesh(m, tmp_path / "t.usda").path
        stage = Usd.Stage.Open(str(p))
        tm = UsdGeom.TetMesh(stage.GetPrimAtPath("/Muscle/whole"))
        tets = np.asarray(tm.GetTetVertexIndicesAttr().Get())
        pts = np.asarray(tm.GetPointsAttr().Get(), dtype=float)
        q = element_quality(pts, {"tetra": tets}, "vtk")
        assert q.positive and abs(q.volume / m["whole"].volume() - 1) < 0.005
        subsets = UsdGeom.Subset.GetGeomSubsets(tm, "tetrahedron", "fibreGroup")
        assert {"posterior", "anterior", "marginal"} <= {s.GetPrim().GetName() for s in subsets}
        assert UsdGeom.Subset.ValidateSubsets(subsets, len(tets), "partition")[0]
        pv = UsdGeom.PrimvarsAPI(tm)
        assert len(pv.GetPrimvar("fiber").Get()) == len(tets)


# ------------------------------------------------------------------- the CLI
class TestCli:
    @pytest.mark.parametrize("fmt,name", [("glb", "m.glb"), ("vtu", "m.vtu"), ("msh", "m.msh"), ("inp", "m.inp"),
                                          ("feb", "m.feb"), ("mjcf", "m.xml"), ("exr", "m.exr"), ("usd", "m.usda"),
                                          ("usd-tetmesh", "t.usdc"), ("stl", "m.stl")])
    def test_export_every_format(self, tmp_path, fmt, name, capsys):
        assert main(["export", str(NESTED), "--to", fmt, "-o", str(tmp_path / name)]) == 0
        assert (tmp_path / name).stat().st_size > 0
        assert "wrote" in capsys.readouterr().out

    def test_to_and_suffix_must_agree(self, tmp_path, capsys):
        assert main(["export", str(NESTED), "--to", "vtu", "-o", str(tmp_path / "x.msh")]) == 2
        err = capsys.readouterr().err
        assert "EXPORT_SUFFIX_MISMATCH" in err and "--to msh" in err
        assert not (tmp_path / "x.msh").exists()

    def test_solids_say_they_are_separate(self, tmp_path, capsys):
        assert main(["export", str(NESTED), "--to", "vtu", "-o", str(tmp_path / "s.vtu"), "--solids", "whole,inner",
                     "--resolution", "3", "12", "6"]) == 0
        assert "separate bodies" in capsys.readouterr().out
        side = json.loads((tmp_path / "s.vtu.json").read_text())
        assert side["bodies"] == ["whole", "inner"] and side["mesh"]["separate_bodies"]

    @pytest.mark.parametrize("extra", [["--to", "mjcf", "-o", "m.xml", "--into", "x.osim"],
                                       ["--to", "glb", "-o", "m.glb", "--kind", "tet"],
                                       ["--to", "glb", "-o", "m.glb", "--volume-tolerance", "0.02"],
                                       ["--to", "vtu", "-o", "m.vtu", "--volume-tolerance", "nan"],
                                       ["--to", "osim", "-o", "m.osim", "--solids", "whole"],
                                       ["--to", "osim", "-o", "m.osim", "--origin-body", "tibia"],
                                       ["--to", "vtu", "-o", "m.vtu", "--solids", "whole,whole"],
                                       ["--to", "vtu", "-o", "m.vtu", "--solids", ""]])
    def test_options_that_do_not_apply_are_refused(self, tmp_path, extra, capsys, monkeypatch):
        monkeypatch.chdir(tmp_path)
        assert main(["export", str(NESTED), *extra]) == 2
        assert "PARAMETER_INVALID" in capsys.readouterr().err
        assert not any(tmp_path.iterdir())

    def test_an_output_that_cannot_be_written_is_named(self, tmp_path, capsys):
        (tmp_path / "d.stl").mkdir()
        assert main(["export", str(NESTED), "--to", "stl", "-o", str(tmp_path / "d.stl")]) == 1
        err = capsys.readouterr().err
        assert "FILE_UNWRITABLE" in err and "d.stl:" in err and ".tmp" not in err
        assert [p.name for p in tmp_path.iterdir()] == ["d.stl"]

    def test_unknown_format_is_a_usage_error(self, tmp_path):
        with pytest.raises(SystemExit) as info:
            main(["export", str(NESTED), "--to", "dxf", "-o", str(tmp_path / "x")])
        assert info.value.code == 2

    def test_readme_export_examples_run_as_written(self, tmp_path):
        text = (ROOT / "README.md").read_text()
        block = text.split("### Exports", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
        lines = [ln.split("#", 1)[0].strip() for ln in block.splitlines() if ln.strip().startswith("myosolid export")]
        assert len(lines) >= 5
        shutil.copy(CATALOGUE["vhf-right-soleus"], tmp_path / "muscle.myosolid.json")
        exe = Path(shutil.which("myosolid") or Path(__import__("sys").executable).parent / "myosolid")
        for ln in lines:
            args = shlex.split(ln)
            out = subprocess.run([str(exe), *args[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=300)
            assert out.returncode == 0, (ln, out.stderr)
            assert (tmp_path / args[args.index("-o") + 1]).exists()


class TestLicenceTravels:
    """A share-alike source's licence and attribution go into every file made from it (BodyParts3D: CC BY-SA)."""

    def test_every_export_names_the_licence(self, muscles, tmp_path):
        import struct
        m = muscles["bodyparts3d-right-soleus"]
        lic = m.provenance["license"]
        assert lic == "CC-BY-SA-2.1-JP"
        glb = E.export(m, "glb", tmp_path / "m.glb").path.read_bytes()
        n = struct.unpack_from("<I", glb, 12)[0]
        asset = json.loads(glb[20:20 + n])["asset"]
        assert lic in asset["copyright"] and "Database Center for Life Science" in asset["copyright"]
        assert struct.unpack_from("<I", glb, 8)[0] == len(glb) and n % 4 == 0     # the GLB header still adds up
        for fmt in ("osim", "mjcf"):
            text = E.export(m, fmt, tmp_path / f"m.{fmt}").path.read_text()
            assert lic in text and "Moerman" in text, fmt
        side = tmp_path / "v.vtu.json"
        E.export_volume(m, tmp_path / "v.vtu", volume_tolerance=0.02)
        meta = json.loads(side.read_text())
        assert meta["license"] == lic and "Moerman" in meta["attribution"]
