"""The catalogue: rebuilt byte for byte, strict-valid, provenance, calibrated architecture, its files."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

import myosolid as ms
from myosolid._catalogue import build_catalogue
from myosolid._validate import schema_path

from .rounding import differs

ROOT = Path(__file__).resolve().parents[1]
MUSCLES = ROOT / "muscles"
ENTRIES = ["vhm-right-soleus", "vhf-right-soleus", "bodyparts3d-right-soleus"]
# each source's licence and whom it credits (muscles/sources/*/PROVENANCE.md); share-alike carries over
LICENCES = {"vhm-right-soleus": ("CC-BY-4.0", "Andreassen"), "vhf-right-soleus": ("CC-BY-4.0", "Andreassen"),
            "bodyparts3d-right-soleus": ("CC-BY-SA-2.1-JP", "Database Center for Life Science")}


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory):
    out = tmp_path_factory.mktemp("catalogue")
    return out, build_catalogue(out)


class TestCatalogue:
    def test_rebuild_reproduces_the_committed_files(self, rebuilt):
        """Every file comes back: byte for byte on the machine that built it, and elsewhere up to the last bits
        of floating point (see tests/rounding.py: text, README and pictures the same; numbers within 2.5e-7 relative);
        the index's checksums are of files that may differ so, and are checked against the files below."""
        out, index = rebuilt
        committed = sorted(p.relative_to(MUSCLES) for p in MUSCLES.glob("*-*/*") if p.is_file())
        fresh = sorted(p.relative_to(out) for p in out.glob("*-*/*") if p.is_file())
        assert committed == fresh
        for rel in committed + [Path("index.json")]:
            why = differs(MUSCLES / rel, out / rel, ignore=(rb'"[0-9a-f]{64}"',) if rel.name == "index.json" else ())
            assert why is None, f"{rel} differs ({why}): run myosolid catalogue build"
        for rel in committed:
            if rel.suffix in (".md", ".png"):
                assert (MUSCLES / rel).read_bytes() == (out / rel).read_bytes(), rel

    def test_rounding_comparison_catches_real_changes(self, tmp_path):
        """The comparison above passes the last bits and nothing more: a number off by more than 2.5e-7
        (relative), a word, an integer in a glTF buffer are all caught."""
        a, b = tmp_path / "a.json", tmp_path / "b.json"
        a.write_text('{"x": 382.7349853515625, "n": 29, "g": "posterior"}')
        for text, same in (('{"x": 382.73498535156244, "n": 29, "g": "posterior"}', True),
                           ('{"x": 382.7353, "n": 29, "g": "posterior"}', False),
                           ('{"x": 382.7349853515625, "n": 30, "g": "posterior"}', False),
                           ('{"x": 382.7349853515625, "n": 29, "g": "anterior"}', False)):
            b.write_text(text)
            assert (differs(a, b) is None) == same, text
        glb = MUSCLES / "vhf-right-soleus" / "vhf-right-soleus.glb"
        data = bytearray(glb.read_bytes())
        gltf = json.loads(data[20:20 + int.from_bytes(data[12:16], "little")])
        view = gltf["bufferViews"][gltf["meshes"][0]["primitives"][0]["indices"]]
        at = 20 + int.from_bytes(data[12:16], "little") + 8 + view.get("byteOffset", 0)
        data[at] ^= 1                                    # one triangle index
        (tmp_path / "x.glb").write_bytes(bytes(data))
        assert differs(glb, tmp_path / "x.glb") == "accessor : integers differ"
        data[at] ^= 1
        normals = gltf["bufferViews"][gltf["meshes"][0]["primitives"][0]["attributes"]["NORMAL"]]
        at = 20 + int.from_bytes(data[12:16], "little") + 8 + normals.get("byteOffset", 0)
        data[at:at + 4] = np.float32(np.nan).tobytes()   # a normal that is not a number
        (tmp_path / "x.glb").write_bytes(bytes(data))
        assert differs(glb, tmp_path / "x.glb") == "accessor : numbers differ beyond rounding"
        for x, y in (('"link1"', '"link1.0"'), ('"head-0"', '"head0"'), ("4000000", "4000001"), ("1e999", "-1e999")):
            a.write_text(x)
            b.write_text(y)
            assert differs(a, b) is not None, (x, y)

    def test_index_validates_and_checksums_match(self):
        index = json.loads((MUSCLES / "index.json").read_text())
        jsonschema.validate(index, json.loads(schema_path("catalogue").read_text()))
        import hashlib
        for e in index["entries"]:
            for name, digest in e["files"].items():
                assert hashlib.sha256((MUSCLES / e["id"] / name).read_bytes()).hexdigest() == digest
        assert [e["id"] for e in index["entries"]] == ENTRIES
        assert index["refused"] == []
        assert {e["id"]: e["license"] for e in index["entries"]} == {k: v[0] for k, v in LICENCES.items()}

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_entry_is_strict_valid_with_provenance(self, entry):
        doc = MUSCLES / entry / f"{entry}.myosolid.json"
        report = ms.validate_file(doc, strict=True)
        assert report.counts == {"error": 0, "warning": 0, "info": 0, "hint": 0}
        m = ms.load(doc)
        licence, credit = LICENCES[entry]
        assert m.units == "mm" and m.provenance["license"] == licence
        assert credit in m.provenance["attribution"]
        assert {s["license"] for s in m.provenance["sources"] if s["kind"] == "real"} == {licence}
        readme = (MUSCLES / entry / "README.md").read_text()
        assert f"**Licence: {licence}.**" in readme and ("Share-alike" in readme) == ("-SA-" in licence)
        assert any("modelled" in s for s in m.provenance["modelled"])
        assert {s.get("kind") for s in m.provenance["sources"]} == {"real", "modelled"}
        assert sorted(m.fibre_groups()) == ["anterior", "aponeurosis", "marginal", "posterior", "whole"]
        assert {n.parent for n in m.nesting} == {"whole"} and len(m.nesting) == len(m.solids) - 1
        for rec in m.solids.values():
            assert rec.solid.jacobian_certificate().positive

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_origin_is_proximal(self, entry):
        # the frames as the sources state them (recipes.json): VHM +z inferior, VHF and BodyParts3D +z superior
        superior_z = {"vhm-right-soleus": -1.0, "vhf-right-soleus": 1.0, "bodyparts3d-right-soleus": 1.0}[entry]
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        assert m.muscle["origin"] == "proximal"
        whole = m["whole"]
        top = whole.boundary_mesh((2, 24, 32)).vertices[:, 2] * superior_z
        origin = whole.evaluate([[0.0, 0.0, 0.0]])[0, 2] * superior_z
        insertion = whole.evaluate([[0.0, 0.0, 1.0]])[0, 2] * superior_z
        assert origin > insertion + 200.0                       # the origin end is the proximal (upper) end
        assert origin > np.percentile(top, 95) - 20.0           # and it is the top of the muscle
        for sid, rec in m.solids.items():
            if sid == "whole":
                continue
            chord = rec.solid.evaluate([[0.5, 0.5, 1.0]])[0] - rec.solid.evaluate([[0.5, 0.5, 0.0]])[0]
            assert chord[2] * superior_z < 0, sid               # compartment fibres run distally, origin to insertion

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_compartments_partition_the_muscle(self, entry):
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        kids = [r.solid for sid, r in m.solids.items() if sid != "whole"]
        part = ms.partition_measures(m["whole"], kids, n=2000, seed=11)
        assert part["coverage"] >= 0.98 and part["overlap"] <= 0.005
        assert abs(part["volume_sum_ratio"] - 1.0) < 0.01

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_architecture_against_the_literature(self, entry):
        """Bounds are the published mean +/- 2 SD (Bolsterlee et al. 2018), not what the code produces."""
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        arch = ms.architecture(m, n_fibres=1000)
        for kind in ("solids", "groups"):
            for key, a in arch[kind].items():
                assert 0.0 <= a["pennation_line_of_action_deg"]["p5"] <= a["pennation_line_of_action_deg"]["p95"] < 90.0
                assert a["pcsa_mm2"]["with_pennation"] > 0 and a["pcsa_mm2"]["volume_over_length"] > 0, key
        g = arch["groups"]
        vol = {k: g[k]["volume_mm3"] for k in ("posterior", "anterior", "marginal")}
        share = (vol["posterior"] + vol["marginal"]) / sum(vol.values())
        assert 0.70 <= share <= 0.90                               # 80 +/- 5 %
        pen = {k: g[k]["pennation_line_of_action_deg"]["mean"] for k in vol}
        mean = np.average(list(pen.values()), weights=list(vol.values()))
        assert 25.0 <= mean <= 37.0                                # 31 +/- 3 degrees
        assert 6.0 <= pen["posterior"] - pen["anterior"] <= 18.0   # about 12 degrees more posterior
        lf = np.average([g[k]["fibre_length_mm"]["mean"] for k in vol], weights=list(vol.values()))
        assert 21.0 <= lf <= 53.0                                  # 37 +/- 8 mm
        # an independent pennation for the posterior group: chords against the axis curve's end-to-end line
        post = [r.solid for r in m.solids.values() if r.fibre_group == "posterior"]
        line = m["whole"].evaluate([[0.0, 0.0, 1.0]])[0] - m["whole"].evaluate([[0.0, 0.0, 0.0]])[0]
        line /= np.linalg.norm(line)
        grid = (np.arange(40) + 0.5) / 40
        angles, weights = [], []
        for s in post:
            uv = np.stack(np.meshgrid(grid, grid, indexing="ij"), -1).reshape(-1, 2)
            p0 = s.evaluate(np.column_stack([uv, np.zeros(len(uv))]))
            p1 = s.evaluate(np.column_stack([uv, np.ones(len(uv))]))
            J = s.jacobian(np.column_stack([uv, np.zeros(len(uv))]))
            area = np.linalg.norm(np.cross(J[:, :, 0], J[:, :, 1]), axis=1)
            c = (p1 - p0) / np.linalg.norm(p1 - p0, axis=1, keepdims=True)
            angles.append(np.degrees(np.arccos(np.abs(c @ line))))
            weights.append(area)
        indep = np.average(np.concatenate(angles), weights=np.concatenate(weights))
        assert abs(indep - pen["posterior"]) < 3.0

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_readme_prints_the_computed_numbers(self, entry):
        from myosolid._catalogue import GROUPS
        from myosolid._fibres import architecture_rows
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        arch = ms.architecture(m, n_fibres=1000)
        readme = (MUSCLES / entry / "README.md").read_text()
        for row in architecture_rows(arch, keys=[*GROUPS, "aponeurosis"]):
            assert "| " + " | ".join(row.values()) + " |" in readme
        for sid, rec in m.solids.items():   # the stored reports are the computed ones
            if sid != "whole":
                a = arch["solids"][sid]
                assert rec.architecture_report["pennation_line_of_action_deg"]["mean"] == pytest.approx(
                    a["pennation_line_of_action_deg"]["mean"], rel=1e-9)
        assert "Bolsterlee" in readme and "Modelled, not measured" in readme

    @pytest.mark.parametrize("entry", ENTRIES)
    def test_files_open(self, entry):
        import trimesh
        d = MUSCLES / entry
        for view in ("posterior", "lateral"):
            assert (d / f"{entry}_{view}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        scene = trimesh.load(d / f"{entry}.glb", force="scene")
        muscle = ms.load(d / f"{entry}.myosolid.json")
        assert len(scene.geometry) == len(muscle.solids) - 1        # the compartments; they tile the whole
        total = sum(g.volume for g in scene.geometry.values())
        assert total == pytest.approx(muscle["whole"].volume() * 1e-9, rel=0.02)   # m^3: glTF is in metres
        report = ms.validate_usd(d / f"{entry}.usdc")
        assert report.counts["error"] == 0 and report.counts["warning"] == 0


class TestEntryClaims:
    @pytest.mark.parametrize("entry", ENTRIES)
    def test_readme_layers_are_the_documents_solids(self, entry):
        """The fibre layers the README names per sector are the compartment solids the document holds, counted
        from the solids' ids and from their nesting links' radial extent (layers split the sector in u)."""
        import re
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        readme = (MUSCLES / entry / "README.md").read_text()
        said = re.search(r"fibre layers between the septum and the surface \(([^)]*)\)", readme.replace("\n", " "))
        layers = {name: int(n) for name, n in re.findall(r"`([a-z_0-9]+)` (\d+)", said.group(1))}
        links = {link.child: link for link in m.nesting}
        sectors = [sid for sid in m.solids if sid not in ("whole", "septum")]
        assert sum(layers.values()) == len(sectors)
        for name, n in layers.items():
            mine = [sid for sid in sectors if sid == name or re.fullmatch(rf"{name}_\d+", sid)]
            assert len(mine) == n, name
            radii = sorted({round(float(links[sid].parameters[:, 0].min()), 6) for sid in mine})
            assert len(radii) == n        # each layer starts at its own radius
    @pytest.mark.parametrize("entry", ENTRIES)
    def test_septum_is_the_whole_muscles_cylinder(self, entry):
        """The septum is fitted on the whole muscle's own knot lines: it is the whole's map on U <= u_septum exactly,
        at points no sample was placed on."""
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        u0 = m.extras["catalogue"]["calibration"]["septum_u"]
        p = np.random.default_rng(3).random((2000, 3))
        whole = m["whole"].evaluate(np.column_stack([u0 * p[:, 0], p[:, 1:]]))
        assert np.abs(m["septum"].evaluate(p) - whole).max() < 1e-9

    def test_bodyparts3d_origin_frays_into_small_loops(self):
        """What its README and the catalogue README say: at the levels with more than one loop, what is left out
        is small beside the kept loop (at most 1.4 mm^2), not a second head. Cut here by trimesh, not the library."""
        import lzma

        import trimesh
        entry = "bodyparts3d-right-soleus"
        with lzma.open(MUSCLES / "sources" / "bodyparts3d-soleus" / "FMA22558.stl.xz") as f:
            mesh = trimesh.load(trimesh.util.wrap_as_stream(f.read()), file_type="stl")
        m = ms.load(MUSCLES / entry / f"{entry}.myosolid.json")
        levels = m.solids["whole"].fit_report["contours"]["heights_mm"]
        multi = {}
        for z in levels:
            path = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
            areas = sorted((abs(0.5 * np.sum(q[:-1, 0] * q[1:, 1] - q[1:, 0] * q[:-1, 1])) for q in path.discrete),
                           reverse=True)   # the shoelace formula on each closed loop trimesh traced
            if len(areas) > 1:
                multi[round(z)] = (areas[0], sum(areas[1:]))
        assert sorted(multi) == [370, 380]
        assert all(left < 1.5 and left < 0.2 * kept for kept, left in multi.values())
        readme = (MUSCLES / entry / "README.md").read_text()
        import re
        said = {int(z): (float(k), float(lo)) for z, lo, k in
                re.findall(r"z = (\d+) mm: \d+ loops, ([\d.]+) mm\^2 left out beside ([\d.]+) mm\^2 kept", readme)}
        assert sorted(said) == sorted(multi)
        for z, (kept, left) in multi.items():
            assert said[z][0] == pytest.approx(kept, abs=0.06) and said[z][1] == pytest.approx(left, abs=0.006)
        moved = m.solids["whole"].fit_report["parameters"]["untangled_sections"]
        assert f"| {len(moved)}, at z = " in readme and m["whole"].jacobian_certificate().positive
        # the project README and the catalogue README say the same of it
        assert (f"the BodyParts3D soleus included ({len(moved)} sections untangled, at most "
                f"{max(x['moved_mm'] for x in moved):.2f} mm)") in " ".join((ROOT / "README.md").read_text().split())
        catalogue = " ".join((MUSCLES / "README.md").read_text().split())
        assert f"needs this at {len(moved)} sections" in catalogue
        assert f"(at most {max(left for _, left in multi.values()):.1f} mm^2 beside the kept section)" in catalogue


def test_compartment_refinement_is_bounded_before_work(monkeypatch):
    """A parent whose compartments would need ever finer lattices is refused before the lattice is fitted."""
    import myosolid._compartments as C
    m = ms.load(MUSCLES / "vhf-right-soleus" / "vhf-right-soleus.myosolid.json")
    fitted = []
    monkeypatch.setattr(C, "MAX_COMPARTMENT_POINTS", 10)
    monkeypatch.setattr(C, "_fit_region", lambda *a: fitted.append(a) or (_ for _ in ()).throw(AssertionError))
    with pytest.raises(ms.ParameterError, match="within 10 control points"):
        C._fit_positive(m["whole"], C._Septum(0.1), "cylinder")
    assert fitted == []
