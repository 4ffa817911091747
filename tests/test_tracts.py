"""Fibres from measured data: reading tracts, cleaning them, fibre-aligned solids and the fibre field.

The tractography here is synthetic (``tests/synthetic_tracts.py``): a known fibre field in a known surface,
noisy, truncated and with spurious tracts, so every answer is exact. Goals are measured on tracts held out
from the fit (every other one), against their own tangents and against the k-nearest-neighbour field of the
fitted tracts at the same points; and against the exact field.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

import myosolid as ms
from myosolid._fibre_solids import tract_tangents
from myosolid._reconstruct import closest_points
from myosolid._tracts import TRACT_LIMITS, SurfaceTest
from tests import synthetic_tracts as st


def _angles(a, b):
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("nd,nd->n", a, b)), 0.0, 1.0)))


@pytest.fixture(scope="module")
def data():
    mesh = st.spindle_mesh()
    tracts, info = st.tractography(300, seed=0)
    return mesh, tracts, info


@pytest.fixture(scope="module")
def whole(data):
    return ms.reconstruct_mesh(data[0], spacing=10.0, origin="low", report=False).solid


# ------------------------------------------------------------------ reading
class TestReadTracts:
    WRITERS = {"csv": (".csv", st.write_csv, 1e-6), "trk": (".trk", st.write_trk, 1e-4),
               "tck": (".tck", st.write_tck, 1e-4), "vtk": (".vtk", st.write_vtk, 1e-6),
               "vtk-binary": (".vtk", st.write_vtk_binary, 1e-4), "vtp": (".vtp", st.write_vtp, 1e-12),
               "vtp-binary": (".vtp", lambda p, t: st.write_vtp(p, t, binary=True), 0.0),
               "mat": (".mat", st.write_mat, 0.0)}

    @pytest.mark.parametrize("kind", sorted(WRITERS))
    def test_every_format_reads_back_what_was_written(self, data, tmp_path, kind):
        tracts = data[1][:40]
        suffix, writer, tol = self.WRITERS[kind]
        path = tmp_path / f"t{suffix}"
        writer(path, tracts)
        got = ms.read_tracts(path)
        assert len(got) == len(tracts)
        for a, b in zip(got.polylines, tracts, strict=True):
            assert a.shape == b.shape and np.abs(a - b).max() <= tol
        assert got.source["units"] == "mm" and got.source["format"] == suffix[1:]
        assert ("RAS+" in got.source["frame"]) == (suffix in (".trk", ".tck"))

    def test_trk_points_come_back_through_the_voxel_to_ras_affine(self, data, tmp_path):
        """A .trk whose header maps voxels to RAS with a shift: nibabel returns world millimetres, unchanged."""
        aff = np.diag([2.0, 2.0, 2.0, 1.0])
        aff[:3, 3] = [-100.0, 20.0, 5.0]
        tr = data[1][:10]
        got = ms.read_tracts(st.write_trk(tmp_path / "a.trk", tr, affine=aff))
        assert max(np.abs(a - b).max() for a, b in zip(got.polylines, tr, strict=True)) < 1e-4

    def test_csv_groups_and_order(self, tmp_path):
        p = tmp_path / "t.csv"
        p.write_text("tract,group,index,x,y,z\na,deep,1,0,0,1\na,deep,0,0,0,0\nb,superficial,0,1,0,0\n"
                     "b,superficial,1,1,0,1\n")
        got = ms.read_tracts(p)
        assert got.groups == ["deep", "superficial"] and got.ids == ["a", "b"]
        assert np.array_equal(got.polylines[0][:, 2], [0.0, 1.0])   # sorted by index

    @pytest.mark.parametrize("content, code, where", [
        ("tract,x,y,z\na,0,0,zero\n", "TRACTS_INVALID", "line 2"),
        ("tract,x,y,z\na,0,0,nan\na,0,0,1\n", "TRACTS_NOT_FINITE", "line 2"),
        ("tract,x,y,z\na,0,0,0\nb,0,0,1\n", "TRACTS_EMPTY", "no tract with two"),
        ("x,y,z\n0,0,0\n", "TRACTS_INVALID", "header"),
        ("tract,group,x,y,z\na,g1,0,0,0\na,g2,0,0,1\n", "TRACTS_INVALID", "line 3"),
    ])
    def test_bad_csv_has_a_code_and_a_place(self, tmp_path, content, code, where):
        p = tmp_path / "bad.csv"
        p.write_text(content)
        with pytest.raises(ms.ReconstructionError, match=where) as e:
            ms.read_tracts(p)
        assert e.value.code == code

    def test_a_mat_file_with_a_bad_index_names_the_row(self, tmp_path):
        import scipy.io

        p = tmp_path / "t.mat"
        scipy.io.savemat(str(p), {"tracts_xyz": np.zeros((3, 10)), "fibindex": np.array([[1.0, 5.0], [6.0, 11.0]])})
        with pytest.raises(ms.ReconstructionError, match="fibindex row 2") as e:
            ms.read_tracts(p)
        assert e.value.code == "TRACTS_INVALID"
        scipy.io.savemat(str(p), {"xyz": np.zeros((3, 10))})
        with pytest.raises(ms.ReconstructionError, match="tracts_xyz") as e:
            ms.read_tracts(p)
        assert e.value.code == "TRACTS_INVALID"

    def test_compressed_arrays_cannot_inflate_past_the_limits(self, tmp_path, monkeypatch):
        """A zlib-compressed .vtp block that inflates beyond the size its header states, or a header beyond the
        read limits, is refused before memory grows; likewise a .mat whose arrays are beyond them."""
        import base64
        import zlib

        import scipy.io

        def vtp(raw_points: bytes, stated: int) -> str:
            comp = zlib.compress(raw_points)
            hdr = np.array([1, stated, stated, len(comp)], dtype="<u4").tobytes()
            pts = base64.b64encode(hdr).decode() + base64.b64encode(comp).decode()
            conn = " ".join(map(str, range(4)))
            return ('<?xml version="1.0"?><VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
                    'header_type="UInt32" compressor="vtkZLibDataCompressor"><PolyData><Piece NumberOfPoints="4" '
                    'NumberOfLines="1"><Points><DataArray type="Float64" NumberOfComponents="3" format="binary">'
                    f'{pts}</DataArray></Points><Lines><DataArray type="Int64" Name="connectivity" format="ascii">'
                    f'{conn}</DataArray><DataArray type="Int64" Name="offsets" format="ascii">4</DataArray></Lines>'
                    "</Piece></PolyData></VTKFile>")

        good = np.array([[0.0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 3]]).tobytes()
        (tmp_path / "ok.vtp").write_text(vtp(good, len(good)))
        assert np.array_equal(ms.read_tracts(tmp_path / "ok.vtp").polylines[0][:, 2], [0, 1, 2, 3])
        (tmp_path / "bomb.vtp").write_text(vtp(good + bytes(10 ** 6), len(good)))   # states 96 bytes, holds 1 MB
        with pytest.raises(ms.ReconstructionError, match="beyond its stated size") as e:
            ms.read_tracts(tmp_path / "bomb.vtp")
        assert e.value.code == "TRACTS_INVALID"
        monkeypatch.setitem(TRACT_LIMITS, "max_points", 2)
        with pytest.raises(ms.ReconstructionError, match="uncompressed") as e:
            ms.read_tracts(tmp_path / "ok.vtp")
        assert e.value.code == "TRACTS_TOO_LARGE"
        scipy.io.savemat(str(tmp_path / "big.mat"), {"tracts_xyz": np.zeros((3, 10)), "fibindex": [[1.0, 10.0]]},
                         do_compression=True)
        with pytest.raises(ms.ReconstructionError, match="tracts_xyz has shape") as e:
            ms.read_tracts(tmp_path / "big.mat")
        assert e.value.code == "TRACTS_TOO_LARGE"

    def test_metres_are_refused_as_not_millimetres(self, data, tmp_path):
        p = st.write_csv(tmp_path / "m.csv", [t / 1000.0 for t in data[1][:20]])
        with pytest.raises(ms.ReconstructionError, match="not in millimetres") as e:
            ms.read_tracts(p)
        assert e.value.code == "TRACTS_UNITS"

    def test_files_that_are_not_tracts(self, tmp_path):
        for path, code in ((tmp_path / "missing.trk", "TRACTS_UNREADABLE"), (tmp_path / "t.xyz", "TRACTS_FORMAT"),
                           (tmp_path, "TRACTS_FORMAT")):
            with pytest.raises(ms.ReconstructionError) as e:
                ms.read_tracts(path)
            assert e.value.code == code
        (tmp_path / "folder.csv").mkdir()
        with pytest.raises(ms.ReconstructionError) as e:
            ms.read_tracts(tmp_path / "folder.csv")
        assert e.value.code == "TRACTS_UNREADABLE"
        (tmp_path / "junk.trk").write_bytes(b"\x00" * 2000)
        with pytest.raises(ms.ReconstructionError) as e:
            ms.read_tracts(tmp_path / "junk.trk")
        assert e.value.code == "TRACTS_INVALID"

    def test_limits_apply_before_the_points_are_read(self, data, tmp_path, monkeypatch):
        p = st.write_trk(tmp_path / "a.trk", data[1][:30])
        monkeypatch.setitem(TRACT_LIMITS, "max_tracts", 10)
        with pytest.raises(ms.ReconstructionError, match="header says 30") as e:
            ms.read_tracts(p)
        assert e.value.code == "TRACTS_TOO_LARGE"
        monkeypatch.setitem(TRACT_LIMITS, "max_bytes", 100)
        with pytest.raises(ms.ReconstructionError, match="bytes") as e:
            ms.read_tracts(p)
        assert e.value.code == "TRACTS_TOO_LARGE"


# ------------------------------------------------------------------ the surface and cleaning
class TestSurfaceTest:
    def test_inside_agrees_with_the_exact_box(self):
        m = trimesh.creation.box((20.0, 10.0, 30.0))
        rng = np.random.default_rng(0)
        p = rng.uniform(-15, 15, (20000, 3))
        exact = np.all(np.abs(p) < [10.0, 5.0, 15.0], axis=1)
        assert np.array_equal(SurfaceTest(m).inside(p), exact)

    def test_inside_agrees_with_the_analytic_spindle(self, data):
        rng = np.random.default_rng(1)
        p = rng.uniform([-25, -13, -5], [25, 13, 165], (40000, 3))
        got = SurfaceTest(data[0]).inside(p)
        exact = st.inside(p)
        _, d = closest_points(data[0], p)
        far = d > 0.3      # the polygon and the analytic surface differ by less than this
        assert np.array_equal(got[far], exact[far])

    def test_crossings_lie_on_the_surface(self, data):
        s = SurfaceTest(data[0])
        a = np.array([[0.0, 0.0, 80.0]] * 5)
        b = a + np.array([[40, 0, 0], [0, 30, 0], [-40, 5, 0], [0, -30, 10], [5, 5, 200]])
        x = s.crossing(a, b)
        _, d = closest_points(data[0], x)
        assert d.max() < 1e-3


class TestCleanTracts:
    @pytest.fixture(scope="class")
    @classmethod
    def cleaned(cls, data):
        mesh, tracts, info = data
        return ms.clean_tracts(ms.Tracts(tracts, ["belly"] * len(tracts)), mesh, [0.0, 0.0, 1.0]), info

    def test_every_tract_is_accounted_for(self, cleaned):
        c, info = cleaned
        r = c.report
        assert r["kept"] + sum(r["dropped"].values()) == r["read"] == len(info)
        assert r["kept"] == len(c.tracts) == len(c.kept)

    def test_spurious_tracts_go_and_real_ones_stay(self, cleaned):
        c, info = cleaned
        kept = set(c.kept.tolist())
        spurious = [i for i, x in enumerate(info) if x is None]
        real = [i for i, x in enumerate(info) if x is not None]
        assert sum(i not in kept for i in spurious) >= 0.8 * len(spurious)
        assert sum(i in kept for i in real) >= 0.85 * len(real)

    def test_kept_tracts_run_origin_to_insertion_and_end_on_the_surface(self, cleaned, data):
        c, _ = cleaned
        assert all((x[-1] - x[0])[2] > 0 for x in c.tracts.polylines)
        ends = np.array([x[[0, -1]] for x in c.tracts.polylines]).reshape(-1, 3)
        _, d = closest_points(data[0], ends)
        assert np.percentile(d, 99) < 0.01     # extrapolated and cut ends: on the surface
        assert c.report["extrapolated"] > 0 and c.report["truncated_at_surface"] > 0

    def test_extrapolated_length_matches_the_true_fascicle(self, cleaned):
        """Tracts cut short by tracking come back to their true length (the field is known) within 10 %."""
        c, info = cleaned
        got = ms.tract_architecture(c.tracts.polylines, line=[0, 0, 1], volume_mm3=1.0)
        true = np.mean([np.linalg.norm(np.diff(info[i]["fascicle"], axis=0), axis=1).sum() for i in c.kept
                        if info[i] is not None])
        assert abs(got["fascicle_length_mm"]["mean"] / true - 1) < 0.10

    def test_tracts_in_another_frame_are_refused(self, data):
        mesh, tracts, _ = data
        with pytest.raises(ms.ReconstructionError, match="one frame") as e:
            ms.clean_tracts(ms.Tracts([t + 1000.0 for t in tracts[:20]], ["a"] * 20), mesh, [0, 0, 1])
        assert e.value.code == "TRACTS_OUTSIDE"

    def test_dropping_everything_says_why(self, data):
        mesh, tracts, _ = data
        with pytest.raises(ms.ReconstructionError, match="too_short") as e:
            ms.clean_tracts(ms.Tracts(tracts[:20], ["a"] * 20), mesh, [0, 0, 1], min_length_mm=1000.0)
        assert e.value.code == "TRACTS_NONE_KEPT"


# ------------------------------------------------------------------ fibre-aligned solids, held out
@pytest.fixture(scope="module")
def fitted(data, whole):
    mesh, tracts, info = data
    fit_half = ms.Tracts([tracts[i] for i in range(0, len(tracts), 2)], ["belly"] * len(range(0, len(tracts), 2)))
    solids, report = ms.reconstruct_tracts(whole, mesh, fit_half)
    muscle = ms.Muscle(solids={"whole": ms.SolidRecord("whole", whole, fibre_group="whole")})
    ms.add_fibre_solids(muscle, solids)
    held = [tracts[i] for i in range(1, len(tracts), 2) if info[i] is not None]
    pts = np.concatenate(held)
    tang = np.concatenate([tract_tangents(x) for x in held])
    inside = st.inside(pts)
    return muscle, solids, report, pts[inside], tang[inside]


class TestFibreSolids:
    def test_the_solid_is_certified_and_nested(self, fitted, whole):
        muscle, solids, report, _, _ = fitted
        (fs,) = solids
        assert fs.solid.topology == "box"
        assert fs.solid.jacobian_certificate().status == "positive"
        link = muscle.nesting[0]
        assert (link.child, link.parent, link.stores) == (fs.id, "whole", "sample_points")
        again = ms.nested_solid(link, whole, fs.solid)
        # the link's parameters locate the samples to the inversion's tolerance; the refit carries that over
        diagonal = float(np.linalg.norm(np.ptp(fs.solid.control_points.reshape(-1, 3), axis=0)))
        assert np.abs(again.control_points - fs.solid.control_points).max() < 1e-10 * diagonal

    def test_the_document_validates(self, fitted, tmp_path):
        muscle = fitted[0]
        p = ms.save(muscle, tmp_path / "m.myosolid.json")
        rep = ms.validate_file(p)
        assert rep.valid, rep.issues

    def test_goals_on_held_out_tracts(self, fitted):
        muscle, solids, _, pts, tang = fitted
        f = ms.fibre_field(muscle, pts)
        assert "whole" not in f.solids         # the whole muscle's w is no fibre once measured ones are in
        ok = f.defined
        assert ok.mean() >= 0.95
        ang = _angles(f.direction[ok], tang[ok])
        assert np.median(ang) <= 10.0 and np.percentile(ang, 90) <= 25.0
        assert f.inside.mean() >= 0.75      # inside the fibre-aligned solid itself; the rest within its reach

    def test_no_worse_than_the_nearest_tracts(self, fitted, data):
        muscle, solids, _, pts, tang = fitted
        mesh, tracts, info = data
        fit_half = [tracts[i] for i in range(0, len(tracts), 2)]
        c = ms.clean_tracts(ms.Tracts(fit_half, ["belly"] * len(fit_half)), mesh, [0, 0, 1])
        fp = np.concatenate(c.tracts.polylines)
        ft = np.concatenate([tract_tangents(x) for x in c.tracts.polylines])
        _, idx = cKDTree(fp).query(pts, k=5)
        k = ft[idx]
        k = k * np.sign(np.einsum("nkd,nd->nk", k, k[:, 0]))[..., None]
        knn = k.sum(axis=1)
        knn /= np.linalg.norm(knn, axis=1, keepdims=True)
        f = ms.fibre_field(muscle, pts)
        ok = f.defined
        ours, theirs = _angles(f.direction[ok], tang[ok]), _angles(knn[ok], tang[ok])
        assert np.median(ours) <= np.median(theirs)
        assert np.percentile(ours, 90) <= np.percentile(theirs, 90)
        # against the exact field the solid is far closer than the nearest tracts are
        truth = st.field(pts[ok])
        assert np.median(_angles(f.direction[ok], truth)) < 0.5 * np.median(_angles(knn[ok], truth))
        assert np.median(_angles(f.direction[ok], truth)) < 3.0

    def test_w_runs_origin_to_insertion(self, fitted):
        fs = fitted[1][0]
        g = np.random.default_rng(3).random((200, 3))
        dw = fs.solid.jacobian(g)[:, :, 2]
        assert np.all(dw[:, 2] > 0)       # +z is origin to insertion here

    def test_architecture_beside_the_truth(self, fitted, data):
        """Pennation against the line of action: from the solid, from the tracts, and from the exact fascicles."""
        report = fitted[2]
        _, _, info = data
        true = np.array([x["fascicle"][-1] - x["fascicle"][0] for x in info if x is not None])
        true /= np.linalg.norm(true, axis=1, keepdims=True)
        line = np.asarray(report["architecture"]["from_tracts"]["fibres"]["line_of_action"])
        exact = np.degrees(np.arccos(np.abs(true @ line))).mean()
        a = report["architecture"]["from_solids"]["fibres"]["pennation_line_of_action_deg"]["mean"]
        b = report["architecture"]["from_tracts"]["fibres"]["pennation_line_of_action_deg"]["mean"]
        assert abs(a - exact) < 2.0 and abs(b - exact) < 2.0
        assert report["cleaning"]["kept"] >= 120
        follow = report["solids"]["fibres"]["follow"]
        assert follow["distance_to_fibre_mm"]["mean"] < 1.0

    def test_groups_give_one_solid_each(self, data, whole, tmp_path):
        mesh, tracts, info = data
        real = [t for t, i in zip(tracts, info, strict=True) if i is not None][:200]
        groups = ["left" if t[:, 0].mean() < 0 else "right" for t in real]
        solids, report = ms.reconstruct_tracts(whole, mesh, ms.Tracts(real, groups))
        assert sorted(s.group for s in solids) == ["left", "right"]
        muscle = ms.add_fibre_solids(ms.Muscle(solids={"whole": ms.SolidRecord("whole", whole, fibre_group="whole")}),
                                     solids)
        assert muscle.solids["whole"].fibre_group is None    # measured fibres: not a partition of the muscle
        rep = ms.validate_file(ms.save(muscle, tmp_path / "two.myosolid.json"))
        assert rep.valid, rep.issues
        for s in solids:
            x = s.solid.evaluate(np.random.default_rng(0).random((100, 3)))
            assert np.median(np.sign(x[:, 0])) == (-1 if s.group == "left" else 1)

    def test_exports_give_every_element_a_measured_fibre(self, fitted):
        """The whole muscle carries no fibres of its own: cells outside the fibre-aligned solid take the nearest
        one's direction, never the whole muscle's lengthwise w; point fibres follow the same rule."""
        from myosolid._volmesh import muscle_mesh

        muscle, solids, _, _, _ = fitted
        vm, summary = muscle_mesh(muscle, (4, 24, 16))
        for t, cells in vm.cells.items():
            centres = vm.points[cells].mean(axis=1)
            truth = st.field(centres)
            got = vm.cell_data["fiber"][t]
            ang = _angles(got, truth)
            assert np.percentile(ang, 95) < 10.0, np.percentile(ang, 95)
            assert set(np.unique(vm.cell_data["solid_id"][t])) == {vm.solids.index("fibres")}
        pang = _angles(vm.point_data["fiber"], st.field(vm.points))
        assert np.percentile(pang, 95) < 10.0

    def test_duplicate_tracts_are_no_singular_sweep(self, data, whole):
        mesh, tracts, info = data
        real = [t for t, i in zip(tracts, info, strict=True) if i is not None][:60]
        solids, _ = ms.reconstruct_tracts(whole, mesh, ms.Tracts(real + real, ["whole"] * 120))
        assert solids[0].solid.jacobian_certificate().status == "positive"

    def test_too_few_tracts_in_a_group(self, data, whole):
        mesh, tracts, info = data
        real = [t for t, i in zip(tracts, info, strict=True) if i is not None][:60]
        with pytest.raises(ms.ReconstructionError, match="'tiny' has") as e:
            ms.reconstruct_tracts(whole, mesh, ms.Tracts(real, ["big"] * 55 + ["tiny"] * 5))
        assert e.value.code == "TRACTS_TOO_FEW"


class TestFibreField:
    @pytest.fixture(scope="class")
    @classmethod
    def muscle(cls):
        outer = ms.box((40.0, 40.0, 100.0), origin=(-20.0, -20.0, 0.0), shape=(4, 4, 4))
        inner = ms.box((10.0, 10.0, 30.0), origin=(-5.0, -5.0, 35.0), shape=(4, 4, 4))
        # the inner box's w runs along +x: fibres across the outer box's
        cp = inner.control_points.copy()
        rot = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])      # (x, y, z) -> (z, y, -x) about the centre
        c = np.array([0.0, 0.0, 50.0])
        cp = (cp - c) @ rot.T + c
        inner = ms.BSplineSolid.from_bases(inner.bases, cp, "box")
        m = ms.Muscle(solids={"whole": ms.SolidRecord("whole", outer, fibre_group="whole"),
                              "inner": ms.SolidRecord("inner", inner, fibre_group="posterior")})
        m.nesting.append(ms.embed(inner, outer, child_id="inner", parent_id="whole"))
        return m

    def test_directions_owners_and_flags(self, muscle):
        pts = np.array([[0.0, 0.0, 50.0], [0.0, 0.0, 5.0], [100.0, 0.0, 0.0], [0.0, 0.0, 74.0]])
        f = ms.fibre_field(muscle, pts, reach_mm=0.0)
        assert f.ids() == ["inner", "whole", None, "whole"]
        want = np.array([[1.0, 0, 0], [0, 0, 1]])   # inner: its w (once +z) turned to +x
        assert np.abs(np.abs(f.direction[:2]) - np.abs(want)).max() < 1e-12
        assert f.inside.tolist() == [True, True, False, True]
        assert np.all(np.isnan(f.direction[2]))

    def test_reach_extends_the_nested_field_to_the_rim(self, muscle):
        """A point 4 mm beyond the inner box: the inner box's direction with reach 5, the whole's with reach 0."""
        p = np.array([[0.0, 0.0, 59.0]])    # the rotated inner box spans x in [-15, 15], y in [-5, 5], z in [45, 55]
        f0 = ms.fibre_field(muscle, p, reach_mm=0.0)
        f5 = ms.fibre_field(muscle, p, reach_mm=5.0)
        assert f0.ids() == ["whole"] and f5.ids() == ["inner"]
        assert abs(f5.distance[0] - 4.0) < 1e-6 and not f5.inside[0]

    def test_reach_stays_inside_the_muscle(self, muscle):
        """Beyond the muscle (the outer box) nothing is reached, however near a fibre-aligned solid."""
        f = ms.fibre_field(muscle, np.array([[0.0, 0.0, 101.0], [0.0, 0.0, 54.0]]), reach_mm=1000.0)
        assert f.ids() == [None, "inner"]

    def test_bad_arguments_have_codes(self, muscle):
        for kw, match in (({"solids": ["nope"]}, "no solid 'nope'"), ({"reach_mm": -1.0}, "reach_mm"),
                          ({"reach_mm": float("nan")}, "reach_mm")):
            with pytest.raises(ms.ParameterError, match=match):
                ms.fibre_field(muscle, np.zeros((1, 3)), **kw)
        muscle.solids["inner"].fibre_group = None
        try:
            with pytest.raises(ms.ParameterError, match="no fibre group"):
                ms.fibre_field(muscle, np.zeros((1, 3)), solids=["inner"])
        finally:
            muscle.solids["inner"].fibre_group = "posterior"

    def test_span_boxes_keep_every_point_of_the_solid(self):
        """The prefilter before inversion keeps every point of a solid (its own points, and points within the
        inversion tolerance of them) and drops only points that inversion finds outside: a compartment of the
        catalogue against plain inversion of the same points, and the whole muscle's rim across the seam of v."""
        from myosolid._nesting import invert, may_contain

        m = ms.load(Path(__file__).resolve().parents[1] / "muscles/vhm-right-soleus/vhm-right-soleus.myosolid.json")
        comp = next(r.solid for i, r in m.solids.items() if r.fibre_group == "posterior")
        rng = np.random.default_rng(5)
        inside = comp.evaluate(rng.uniform(0.0, 1.0, (3000, 3)))
        nudge = rng.normal(size=inside.shape)
        nudge *= 0.9 * comp.tolerances.inversion / np.linalg.norm(nudge, axis=1, keepdims=True)
        assert may_contain(comp, inside).all() and may_contain(comp, inside + nudge).all()
        lo, hi = m["whole"].bounding_box()
        pts = rng.uniform(lo, hi, (3000, 3))
        keep = may_contain(comp, pts)
        _, found = invert(comp, pts)
        assert not np.any(found & ~keep) and 0 < keep.sum() < len(pts)
        assert (~keep).sum() > 0.5 * len(pts)      # most of the muscle's box is outside this compartment's boxes
        # the periodic whole: its rim across the seam of v, where the spans' control points wrap round
        whole = m["whole"]
        assert whole.periodic[1]
        v = np.concatenate([rng.uniform(0.0, 2.0, 1000), rng.uniform(-2.0, 0.0, 1000)]) / whole.shape[1] % 1.0
        rim = whole.evaluate(np.stack([np.ones_like(v), v, rng.uniform(0.0, 1.0, v.size)], -1))
        assert may_contain(whole, rim).all()

    def test_exports_use_the_same_field(self, muscle):
        from myosolid._volmesh import muscle_mesh

        vm, _ = muscle_mesh(muscle, (8, 8, 20))
        for t, cells in vm.cells.items():
            centres = vm.points[cells].mean(axis=1)
            f = ms.fibre_field(muscle, centres, solids=["inner"], reach_mm=0.0)
            got = vm.cell_data["fiber"][t]
            sel = f.inside
            assert sel.sum() >= 8
            assert np.abs(np.abs(np.einsum("nd,nd->n", got[sel], f.direction[sel])) - 1).max() < 1e-6


# ------------------------------------------------------------------ the command line
class TestReconstructTractsCommand:
    def test_reconstruct_with_tracts_writes_a_nested_fibre_solid(self, data, tmp_path, capsys):
        from myosolid.cli import main

        mesh, tracts, _ = data
        mesh.export(tmp_path / "spindle.stl")
        st.write_tck(tmp_path / "t.tck", tracts[::2])
        out = tmp_path / "m.myosolid.json"
        rc = main(["reconstruct", str(tmp_path / "spindle.stl"), "--spacing", "10", "--origin", "low", "--tracts",
                   str(tmp_path / "t.tck"), "--fibres-kind", "synthetic", "-o", str(out), "--report",
                   str(tmp_path / "r.json")])
        assert rc == 0
        said = capsys.readouterr().out
        assert "cleaning: kept" in said and "det J positive" in said
        m = ms.load(out)
        assert list(m.solids) == ["whole", "fibres"] and m.nesting[0].child == "fibres"
        assert any("synthetic" in x for x in m.provenance["modelled"])
        rep = json.loads((tmp_path / "r.json").read_text())
        assert rep["tracts"]["cleaning"]["read"] == len(tracts[::2])
        assert ms.validate_file(out).valid

    def test_bundles_at_several_depths_with_intermediate_points(self, data, tmp_path, capsys):
        """Dissection-style bundles (start, two intermediate points, end) at every depth: the fibre-aligned
        solid's w lines pass within a fraction of a millimetre of every digitised point."""
        from myosolid.cli import main

        mesh = data[0]
        mesh.export(tmp_path / "spindle.stl")
        fascicles = [f for f in st.true_fascicles(60, seed=7) if np.linalg.norm(np.diff(f, axis=0), axis=1).sum() > 20]
        rows = ["bundle,group,index,x,y,z"]
        pts = []
        for b, f in enumerate(fascicles):
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(f, axis=0), axis=1))])
            for k, t in enumerate(np.linspace(0.0, s[-1], 4)):
                p = np.array([np.interp(t, s, f[:, d]) for d in range(3)])
                pts.append(p)
                rows.append(f"b{b},posterior,{k},{float(p[0])!r},{float(p[1])!r},{float(p[2])!r}")
        (tmp_path / "bundles.csv").write_text("\n".join(rows) + "\n")
        out = tmp_path / "b.myosolid.json"
        rc = main(["reconstruct", str(tmp_path / "spindle.stl"), "--spacing", "10", "--origin", "low", "--bundles",
                   str(tmp_path / "bundles.csv"), "--fibres-kind", "synthetic", "-o", str(out)])
        assert rc == 0, capsys.readouterr()
        m = ms.load(out)
        fib = m["fibres"]
        assert m.solids["fibres"].fibre_group == "posterior"
        rep = m.solids["whole"].fit_report["tracts"]
        assert rep["cleaning"]["kept"] >= 0.9 * len(fascicles)
        assert rep["solids"]["fibres"]["follow"]["distance_to_fibre_mm"]["mean"] < 0.5
        # the digitised points are on the solid: inside it or within half a millimetre of its boundary (the
        # outermost bundles bound its chart, so some lie on its side faces, a few just beyond)
        x = np.array(pts)
        p, _ = fib.invert(x)
        d = np.linalg.norm(fib.evaluate(np.clip(p, 0.0, 1.0)) - x, axis=1)   # to the nearest point of the box
        assert np.mean(d < 0.5) >= 0.85 and d.max() < 3.0, (np.mean(d < 0.5), d.max())
        assert fib.jacobian_certificate().status == "positive"

    def test_bad_combinations_exit_2_before_work(self, tmp_path, capsys):
        from myosolid.cli import main

        (tmp_path / "ok.csv").write_text("tract,x,y,z\na,0,0,0\na,0,0,1\n")
        for extra, code, said in ((["--report", str(tmp_path / "ok.csv")], "OUTPUT_IS_INPUT", "--report"),
                                  (["--fibre-shape", "1", "1", "1"], "PARAMETER_INVALID", "--fibre-shape"),
                                  (["--max-turn", "-5"], "PARAMETER_INVALID", "--max-turn")):
            rc = main(["reconstruct", str(tmp_path / "ok.csv"), "--spacing", "10", "--tracts", str(tmp_path / "ok.csv"),
                       "-o", str(tmp_path / "o.myosolid.json"), *extra])
            err = capsys.readouterr().err
            assert rc == 2 and code in err and said in err, err

        (tmp_path / "m.stl").write_text("solid x\nendsolid x\n")
        (tmp_path / "t.csv").write_text("tract,x,y,z\n")
        rc = main(["reconstruct", str(tmp_path / "m.stl"), "--spacing", "10", "--tracts", str(tmp_path / "t.csv"),
                   "--bundles", str(tmp_path / "t.csv"), "-o", str(tmp_path / "o.myosolid.json")])
        assert rc == 2 and "PARAMETER_INVALID" in capsys.readouterr().err
        rc = main(["reconstruct", str(tmp_path / "m.stl"), "--spacing", "10", "--tracts", str(tmp_path / "no.csv"),
                   "-o", str(tmp_path / "o.myosolid.json")])
        assert rc == 2 and "FILE_UNREADABLE" in capsys.readouterr().err
