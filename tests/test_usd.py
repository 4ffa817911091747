"""USD: schema freshness, export with previews, lossless import, validation, untrusted files."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracles import random_muscle

import myosolid as ms
from myosolid import _names, _usd
from myosolid._document import dumps, to_document
from myosolid.cli import main

ROOT = Path(__file__).resolve().parents[1]
NESTED = ROOT / "tests" / "conformance" / "valid" / "nested.myosolid.json"


def _doc_text(m):
    return dumps(to_document(m))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("usd")
    m = ms.load(NESTED)
    moved = {1.0: {"whole": m["whole"].transformed(np.diag([1.0, 1.0, 1.2]))},
             2.0: {"whole": m["whole"].transformed(np.diag([1.1, 1.1, 1.0]))}}
    return m, ms.export_usd(m, d / "m.usda", sequence=moved), ms.export_usd(m, d / "m.usdc")


class TestSchema:
    def test_generated_files_are_fresh(self, tmp_path):
        _usd.generate_schema(tmp_path)
        for name in ("plugInfo.json", "generatedSchema.usda"):
            assert (tmp_path / name).read_text() == (_usd.plugin_path() / name).read_text(), name

    def test_1_1_keeps_the_1_0_types(self):
        """Schema 1.1 (the plugin's) holds 1.0's solid and nesting API property for property, so stages written
        for 1.0 read the same; it adds the multiple-apply link API."""
        from pxr import Sdf

        def props(folder):
            layer = Sdf.Layer.FindOrOpen(str(folder / "generatedSchema.usda"))
            out = {}
            for prim in layer.rootPrims:
                out[prim.name] = {p.name: (str(getattr(p, "typeName", "rel")), getattr(p, "default", None),
                                           str(p.variability), tuple(p.GetInfo("allowedTokens") or ()))
                                  for p in prim.properties}
            return out

        old, new = props(ROOT / "schema" / "usd" / "1.0"), props(_usd.plugin_path())
        assert _usd.plugin_path().name == "1.1"
        assert {k: new[k] for k in old} == old
        assert set(new) - set(old) == {"MyosolidLinkAPI"}
        assert set(new["MyosolidLinkAPI"]) == {f"myosolid:link:__INSTANCE_NAME__:{p}"
                                               for p in ("b", "aParameters", "bParameters")}

    def test_plugin_path_imports_no_pxr(self):
        code = "import sys, myosolid; p = myosolid.usd_plugin_path(); print('pxr' in sys.modules, p.is_dir())"
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        assert out.split() == ["False", "True"]

    def test_register_too_late_is_a_clear_error(self):
        code = textwrap.dedent("""
            from pxr import Usd
            Usd.Stage.CreateInMemory().DefinePrim('/x', 'Xform')
            import myosolid
            try:
                myosolid.usd_register()
            except myosolid.MyosolidError as exc:
                print(exc.code)
        """)
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        assert out.strip() == "USD_REGISTER_TOO_LATE"


class TestExport:
    def test_with_plugin_prims_are_typed_and_valid(self, exported):
        from pxr import Usd
        _, usda, usdc = exported
        for path in (usda, usdc):
            stage = Usd.Stage.Open(str(path))
            prim = stage.GetPrimAtPath("/synthetic/whole")
            assert prim.GetTypeName() == "MyosolidBSplineSolid" and prim.IsA(Usd.Typed)
            assert prim.GetPrimTypeInfo().GetSchemaType().typeName == "MyosolidSchemaBSplineSolid"
            inner = stage.GetPrimAtPath("/synthetic/inner")
            assert "MyosolidNestingAPI" in inner.GetAppliedSchemas()
            report = ms.validate_usd(path)
            assert report.counts["error"] == 0 and report.counts["warning"] == 0, report.to_json()

    def test_without_plugin_everything_is_there(self, exported):
        m, usda, usdc = exported
        code = textwrap.dedent(f"""
            import json, sys
            from pxr import Usd, UsdGeom, Gf
            out = {{}}
            for path in {[str(usda), str(usdc)]!r}:
                stage = Usd.Stage.Open(path)
                root = stage.GetDefaultPrim()
                solid = stage.GetPrimAtPath('/synthetic/whole')
                cp = solid.GetAttribute('myosolid:controlPoints')
                cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ['default', 'render', 'proxy'])
                box = cache.ComputeWorldBound(root).ComputeAlignedRange()
                xf = UsdGeom.Xformable(root).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
                out[path] = dict(
                    kind=Usd.ModelAPI(root).GetKind(), xform=solid.IsA(UsdGeom.Xformable),
                    type=str(solid.GetTypeName()),
                    mpu=UsdGeom.GetStageMetersPerUnit(stage), up=str(UsdGeom.GetStageUpAxis(stage)),
                    n=len(cp.Get()), times=list(cp.GetTimeSamples()),
                    authored=sorted(a.GetName() for a in solid.GetAuthoredAttributes()),
                    preview=str(stage.GetPrimAtPath('/synthetic/whole/Preview').GetTypeName()),
                    lods=stage.GetPrimAtPath('/synthetic/whole/Preview').GetVariantSets().GetVariantSet('lod').GetVariantNames(),
                    fibres=len(UsdGeom.BasisCurves(stage.GetPrimAtPath('/synthetic/whole/Fibres')).GetCurveVertexCountsAttr().Get()),
                    mesh_times=list(UsdGeom.Mesh(stage.GetPrimAtPath('/synthetic/whole/Preview')).GetPointsAttr().GetTimeSamples()),
                    extent_times=list(UsdGeom.Boundable(solid).GetExtentAttr().GetTimeSamples()),
                    empty=box.IsEmpty(), size=list(box.GetSize()), identity=xf == Gf.Matrix4d(1))
            print(json.dumps(out))
        """)
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert r.stderr.strip() == "", r.stderr  # opens with no warnings
        info = json.loads(r.stdout)
        wanted = {"myosolid:" + a for a in ("id", "topology", "uCount", "vCount", "wCount", "uOrder", "vOrder",
                                            "wOrder", "uForm", "vForm", "wForm", "uKnots", "vKnots", "wKnots",
                                            "controlPoints", "sampleParameters", "samplePoints", "fibreDirection",
                                            "fibreGroup", "name", "fitReport", "architectureReport", "extras")}
        for i in info.values():
            assert i["kind"] == "component" and i["mpu"] == 0.001 and i["up"] == "Z"
            assert i["type"] == "MyosolidBSplineSolid" and i["xform"]  # the fallback type: an Xform
            assert i["n"] == 96 and wanted <= set(i["authored"]) and "extent" in i["authored"]
            assert i["preview"] == "Mesh" and sorted(i["lods"]) == ["high", "low", "medium"]
            assert i["fibres"] == 64 and not i["empty"] and min(i["size"]) > 10.0 and i["identity"]
        a = info[str(exported[1])]
        assert a["times"] == [1.0, 2.0] and a["mesh_times"] == [1.0, 2.0] and a["extent_times"] == [1.0, 2.0]

    def test_transform_on_the_root_is_preserved(self, tmp_path):
        from pxr import Gf, Usd, UsdGeom
        m = ms.load(NESTED)
        p = ms.export_usd(m, tmp_path / "t.usda")
        stage = Usd.Stage.Open(str(p))
        UsdGeom.Xformable(stage.GetDefaultPrim()).AddTranslateOp().Set(Gf.Vec3d(10, 20, 30))
        stage.GetRootLayer().Save()
        code = (f"from pxr import Usd, UsdGeom; s = Usd.Stage.Open({str(p)!r}); "
                "print(UsdGeom.Xformable(s.GetPrimAtPath('/synthetic/whole')).ComputeLocalToWorldTransform(0)"
                ".ExtractTranslation())")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        assert out.strip() == "(10, 20, 30)"

    def test_atomic_and_extension_checked(self, tmp_path):
        m = ms.load(NESTED)
        with pytest.raises(ms.MyosolidError) as info:
            ms.export_usd(m, tmp_path / "x.obj")
        assert info.value.code == "USD_EXTENSION" and list(tmp_path.iterdir()) == []


class TestRoundTrip:
    def test_documents_come_back_the_same(self, exported):
        m, usda, usdc = exported
        for p in (usda, usdc):
            back = ms.import_usd(p)
            assert _doc_text(back) == _doc_text(m)
            assert np.array_equal(back["whole"].control_points, m["whole"].control_points)

    @settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
    @given(seed=st.integers(0, 2**32 - 1), ext=st.sampled_from([".usda", ".usdc"]))
    def test_random_documents(self, seed, ext, tmp_path_factory):
        m = random_muscle(np.random.default_rng(seed))
        p = ms.export_usd(m, tmp_path_factory.mktemp("rt") / f"r{ext}", lods={"low": (2, 8, 8)}, n_fibres=8)
        assert _doc_text(ms.import_usd(p)) == _doc_text(m)

    def test_ids_that_look_alike_stay_apart(self, tmp_path):
        from pxr import Usd
        src = ROOT / "tests" / "conformance" / "valid" / "ids_alike.myosolid.json"
        m = ms.load(src)
        assert len(m.solids) == 5
        for ext in (".usda", ".usdc"):
            p = ms.export_usd(m, tmp_path / f"ids{ext}", lods={"low": (2, 8, 8)}, n_fibres=4)
            stage = Usd.Stage.Open(str(p))
            names = [c.GetName() for c in stage.GetDefaultPrim().GetChildren()]
            assert sorted(names) == sorted(["part__2d_a", "part_a", "part__2e_a", "Part_a", "part_a_2d"])
            back = ms.import_usd(p)
            assert _doc_text(back) == src.read_text()

    @settings(max_examples=300, deadline=None)
    @given(ids=st.lists(st.one_of(
        st.text(min_size=1, max_size=12),
        st.sampled_from(["def", "class", "over", "None", "true", "rel", "_", "__", "___", "__5f_", "a__b", "1st",
                         "part-a", "part_a", "Part_a", "part.a", "part__2d_a", "x_", "_x", "é", "e\u0301", "😀"]),
        st.from_regex(r"[A-Za-z][A-Za-z0-9_.-]{0,12}", fullmatch=True)), min_size=2, max_size=6, unique=True))
    def test_prim_names_are_injective_identifiers(self, ids):
        from pxr import Sdf
        names = [_names.prim_name(i) for i in ids]
        assert len(set(names)) == len(ids)
        for i, n in zip(ids, names, strict=True):
            assert n.isascii() and Sdf.Path.IsValidIdentifier(n), (i, n)
            assert _names.solid_id_of(n) == i

    @pytest.mark.parametrize("name", ["a__zz_b", "x__", "a__110000_", "__"])
    def test_names_no_id_could_make_are_refused(self, name):
        with pytest.raises(ms.MyosolidError) as info:
            _names.solid_id_of(name)
        assert info.value.code == "USD_PRIM_NAME"

    def test_empty_id_has_no_prim_name(self):
        with pytest.raises(ms.MyosolidError) as info:
            _names.prim_name("")
        assert info.value.code == "USD_PRIM_NAME"

    def test_cli_export_import(self, tmp_path, capsys):
        usd = tmp_path / "m.usdc"
        assert main(["export", str(NESTED), "--to", "usd", "-o", str(usd)]) == 0
        back = tmp_path / "back.myosolid.json"
        assert main(["import", str(usd), "-o", str(back)]) == 0
        # lossless: the document that comes back is the source, byte for byte (generator and provenance included)
        assert back.read_text() == NESTED.read_text()
        assert np.array_equal(ms.load(back)["whole"].control_points, ms.load(NESTED)["whole"].control_points)
        assert main(["validate", str(usd)]) == 0
        assert sorted(p.name for p in tmp_path.iterdir()) == ["back.myosolid.json", "m.usdc"]
        # the commands that read a muscle take the stage as they take the document
        capsys.readouterr()
        for cmd in (["info", "--json"], ["architecture", "--json", "--fibres", "50"]):
            outs = []
            for src in (NESTED, usd):
                assert main([*cmd, str(src)]) == 0
                got = json.loads(capsys.readouterr().out)
                got.pop("file", None)
                outs.append(got)
            assert outs[0] == outs[1], cmd


def _broken(tmp_path, edit, name="b.usda"):
    from pxr import Usd
    p = ms.export_usd(ms.load(NESTED), tmp_path / name, lods={"low": (2, 8, 8)}, n_fibres=4)
    stage = Usd.Stage.Open(str(p))
    edit(stage)
    stage.GetRootLayer().Save()
    return p


class TestValidation:
    def test_broken_stages_give_codes(self, tmp_path):
        from pxr import Sdf, Vt

        def knots(stage):
            a = stage.GetPrimAtPath("/synthetic/whole").GetAttribute("myosolid:uKnots")
            a.Set(Vt.DoubleArray(list(a.Get())[:-1]))

        def target(stage):
            stage.GetPrimAtPath("/synthetic/inner").GetRelationship("myosolid:nesting:parent").SetTargets(
                [Sdf.Path("/synthetic/nobody")])

        def axis(stage):
            a = stage.GetPrimAtPath("/synthetic/whole").GetAttribute("myosolid:controlPoints")
            pts = np.array(a.Get())
            pts[4] += 1.0  # control point (0, 1, 0)
            a.Set(Vt.Vec3dArray.FromNumpy(pts))

        for edit, check in ((knots, "KNOT_COUNT"), (target, "NESTING_TARGET_MISSING"), (axis, "AXIS_NOT_COLLAPSED")):
            report = ms.validate_usd(_broken(tmp_path, edit, f"{check}.usda"))
            codes = {(i.code, i.args.get("check")) for i in report.issues}
            assert ("USD_SCHEMA_CHECK", check) in codes and not report.valid

    def test_document_checks_run_on_stages(self, tmp_path):
        def group(stage):
            stage.GetPrimAtPath("/synthetic/whole").GetAttribute("myosolid:fibreGroup").Set("deep")
        report = ms.validate_usd(_broken(tmp_path, group))
        assert [(i.code, i.pointer) for i in report.issues] == [
            ("FIBRE_GROUP_UNKNOWN", "/synthetic#/solids/0/fibres/group")]

    def test_untrusted_files_are_refused(self, tmp_path):
        # the documents sit in tmp_path/doc; "outside" is next to that folder, still inside tmp_path
        folder = tmp_path / "doc"
        folder.mkdir()
        outside = tmp_path / "outside_asset.usda"
        outside.write_text("#usda 1.0\n")

        def reference(stage):
            stage.GetPrimAtPath("/synthetic/whole").GetReferences().AddReference(str(outside))

        def asset(stage):
            from pxr import Sdf
            stage.GetPrimAtPath("/synthetic").CreateAttribute("texture", Sdf.ValueTypeNames.Asset).Set(
                Sdf.AssetPath("../outside_asset.usda"))

        def variant_reference(stage):
            prim = stage.GetPrimAtPath("/synthetic/whole")
            vset = prim.GetVariantSets().AddVariantSet("look")
            vset.AddVariant("far")
            vset.SetVariantSelection("far")
            with vset.GetVariantEditContext():
                prim.GetReferences().AddReference(str(outside))

        def variant_payload(stage):
            prim = stage.GetPrimAtPath("/synthetic")
            vset = prim.GetVariantSets().AddVariantSet("load")
            vset.AddVariant("p")
            vset.SetVariantSelection("p")
            with vset.GetVariantEditContext():
                prim.GetPayloads().AddPayload("../outside_asset.usda")

        def clips(stage):
            from pxr import Sdf, Usd
            api = Usd.ClipsAPI(stage.GetPrimAtPath("/synthetic/whole"))
            api.SetClipAssetPaths([Sdf.AssetPath("../outside_asset.usda")])
            api.SetClipPrimPath("/x")

        def custom_data(stage):
            from pxr import Sdf
            stage.GetPrimAtPath("/synthetic").SetCustomDataByKey("where", Sdf.AssetPath("../outside_asset.usda"))

        def layer_data(stage):
            from pxr import Sdf
            stage.GetRootLayer().customLayerData = {"a": {"b": Sdf.AssetPath("/etc/passwd")}}

        def time_sample(stage):
            from pxr import Sdf
            a = stage.GetPrimAtPath("/synthetic").CreateAttribute("tex", Sdf.ValueTypeNames.Asset)
            a.Set(Sdf.AssetPath("../outside_asset.usda"), 1.0)

        for edit, code in ((reference, "USD_COMPOSITION_REFUSED"), (asset, "USD_ASSET_OUTSIDE"),
                           (variant_reference, "USD_COMPOSITION_REFUSED"), (variant_payload, "USD_COMPOSITION_REFUSED"),
                           (clips, "USD_COMPOSITION_REFUSED"), (custom_data, "USD_ASSET_OUTSIDE"),
                           (layer_data, "USD_ASSET_OUTSIDE"), (time_sample, "USD_ASSET_OUTSIDE")):
            p = _broken(folder, edit, f"{edit.__name__}.usda")
            assert ms.validate_usd(p).codes() == [code], edit.__name__
            with pytest.raises(ms.DocumentError) as info:
                ms.import_usd(p)
            assert info.value.code == code and code in info.value.report.codes()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["doc", "outside_asset.usda"]   # nothing beyond

    def test_what_usd_can_hold_but_a_document_cannot(self, tmp_path):
        def nan_point(stage):
            a = stage.GetPrimAtPath("/synthetic/whole").GetAttribute("myosolid:controlPoints")
            pts = list(a.Get())
            pts[1] = type(pts[1])(float("nan"), 0.0, 0.0)
            a.Set(pts)

        def duplicate_key(stage):
            a = stage.GetPrimAtPath("/synthetic").GetAttribute("myosolid:document")
            a.Set(a.Get().replace('"units"', '"units": "mm", "units"', 1))

        for edit, code in ((nan_point, "JSON_NON_FINITE"), (duplicate_key, "JSON_DUPLICATE_KEY")):
            p = _broken(tmp_path, edit, f"{edit.__name__}.usda")
            assert code in ms.validate_usd(p).codes() and not ms.validate_usd(p).valid, edit.__name__
            with pytest.raises(ms.MyosolidError) as info:
                ms.import_usd(p)
            assert info.value.code == code

    def test_a_text_layer_with_too_many_prims_is_refused_before_parsing(self, tmp_path):
        from myosolid._usd import USD_LIMITS
        p = tmp_path / "many.usda"
        p.write_text("#usda 1.0\n" + "".join(f'def Xform "p{i}" {{}}\n' for i in range(USD_LIMITS["prims"] + 1)))
        report = ms.validate_usd(p)
        assert report.codes() == ["USD_UNREADABLE"] and "DOCUMENT_TOO_LARGE" in report.issues[0].message
        q = tmp_path / "fine.usda"
        q.write_text("#usda 1.0\n" + "".join(f'def Xform "p{i}" {{}}\n' for i in range(USD_LIMITS["prims"])))
        assert "DOCUMENT_TOO_LARGE" not in " ".join(i.message for i in ms.validate_usd(q).issues)

    @pytest.mark.parametrize("n", [100_000, 100_001])
    def test_compressed_arrays_are_bounded_before_they_are_walked(self, tmp_path, n):
        from myosolid._usd import USD_LIMITS

        def knots(stage):
            from pxr import Vt
            a = stage.GetPrimAtPath("/synthetic/whole").GetAttribute("myosolid:uKnots")
            a.Set(Vt.DoubleArray.FromNumpy(np.zeros(n)))

        assert USD_LIMITS["knots"] == 100_000
        p = _broken(tmp_path, knots, "k.usdc")
        report = ms.validate_usd(p)
        assert not report.valid
        assert ("ARRAY_TOO_LARGE" in report.issues[0].message) == (n > USD_LIMITS["knots"])
        with pytest.raises(ms.DocumentError) as info:
            ms.import_usd(p)
        assert not info.value.report.valid and info.value.code == info.value.report.codes()[0]
        assert ("[ARRAY_TOO_LARGE]" in str(info.value)) == (n > USD_LIMITS["knots"])

    @pytest.mark.parametrize("body", ['def Xform "a" {\n' * 50_000 + "}\n" * 50_000,
                                      'def Xform "a" (\n    customData = {\n' + "dictionary d = {\n" * 50_000
                                      + "}\n" * 50_000 + "}\n)\n{\n}\n"])
    def test_deep_text_layers_are_refused_before_parsing(self, tmp_path, body):
        import subprocess
        import sys
        p = tmp_path / "deep.usda"
        p.write_text("#usda 1.0\n" + body)
        # in a child process: a parser crash would take the test run with it
        code = ("import myosolid as ms, sys; r = ms.validate_usd(sys.argv[1]); print(r.codes()); "
                "print(r.issues[0].message)")
        out = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-1000:]
        assert "USD_UNREADABLE" in out.stdout and "DOCUMENT_TOO_DEEP" in out.stdout
        with pytest.raises(ms.MyosolidError):
            ms.import_usd(p)

    def test_not_a_muscle(self, tmp_path):
        p = tmp_path / "plain.usda"
        p.write_text('#usda 1.0\ndef Xform "World" {}\n')
        codes = ms.validate_usd(p).codes()
        assert "USD_NOT_MYOSOLID" in codes and "USD_VALIDATOR" in codes  # and USD's own: no metersPerUnit...
        q = tmp_path / "junk.usda"
        q.write_text("not usd at all")
        assert ms.validate_usd(q).codes() == ["USD_UNREADABLE"]

    def test_validator_warnings_keep_their_severity(self, tmp_path):
        # A validator registered with UsdValidation stays for the whole process (there is no unregister), so it
        # is registered in a child process: no other test can see it, whatever the order.
        code = textwrap.dedent("""
            import json, sys
            import myosolid as ms
            ms.usd_register()
            from pxr import UsdValidation
            md = UsdValidation.ValidatorMetadata(name="myosolidTest:AlwaysWarns", doc="test", keywords=["test"],
                                                 schemaTypes=[], isTimeDependent=False, isSuite=False)
            UsdValidation.ValidationRegistry().RegisterStageValidator(md, lambda stage, *a: [
                UsdValidation.ValidationError("W", UsdValidation.ValidationErrorType.Warn,
                    [UsdValidation.ValidationErrorSite(stage, stage.GetPseudoRoot().GetPath())], "just a warning")])
            p = ms.export_usd(ms.load(sys.argv[1]), sys.argv[2], lods={"low": (2, 8, 8)}, n_fibres=4)
            report, strict = ms.validate_usd(p), ms.validate_usd(p, strict=True)
            print(json.dumps({"codes": report.codes(), "valid": report.valid, "strict_valid": strict.valid,
                              "severities": [i.severity for i in report.issues]}))
        """)
        r = subprocess.run([sys.executable, "-c", code, str(NESTED), str(tmp_path / "warns.usda")],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        got = json.loads(r.stdout.strip().splitlines()[-1])
        assert got["codes"] == ["USD_VALIDATOR_WARNING"] and got["severities"] == ["warning"] and got["valid"]
        assert not got["strict_valid"]
        assert sorted(p.name for p in tmp_path.iterdir()) == ["warns.usda"]
