"""Animation frames on the real catalogue muscle: attachments honoured, volume kept, compartments equal to a
fresh refit, the tessellation equal to direct evaluation, folds reported; and the ``animate`` command."""

from pathlib import Path

import numpy as np
import pytest

import myosolid as ms
from myosolid.cli import main

VHM = Path(__file__).parents[1] / "muscles/vhm-right-soleus/vhm-right-soleus.myosolid.json"


@pytest.fixture(scope="module")
def vhm():
    return ms.load(VHM)


@pytest.fixture(scope="module")
def pulled(vhm):
    anim = ms.Animation(vhm)
    anim.pull_insertion(4.0, steps=8)
    frames = anim.run(12)
    return anim, frames


class TestFrames:
    def test_attachments_never_move(self, pulled):
        anim, frames = pulled
        rest = anim.rest_samples
        for f in frames:
            assert f.fixed_drift_mm == 0.0
        last = frames[-1].solids[anim.solid_id]
        # measured directly on the refitted solid, at the samples' own parameters
        at = last.evaluate(anim.fit.sample_parameters)
        assert np.abs(at[anim.origin] - rest[anim.origin]).max() < 1e-9
        moved = at[anim.insertion] - rest[anim.insertion]
        # pulled 4 mm as one (every insertion sample by the same vector), then held, away from the origin
        assert np.allclose(moved, moved[0], atol=1e-9) and abs(np.linalg.norm(moved[0]) - 4.0) < 1e-9
        chord = rest[anim.insertion].mean(axis=0) - rest[anim.origin].mean(axis=0)
        assert moved[0] @ chord / (4.0 * np.linalg.norm(chord)) > 0.9

    def test_volume_kept(self, pulled):
        anim, frames = pulled
        v0 = anim.rest.volume()
        for f in frames:
            # the other quadrature (det J over the volume), not the boundary rule the frame used
            v = abs(f.solids[anim.solid_id].signed_volume(method="jacobian"))
            assert abs(v - v0) <= 1e-9 * v0
            assert f.volume_error <= 1e-9

    def test_compartments_equal_a_fresh_refit(self, pulled, vhm):
        anim, frames = pulled
        f = frames[-1]
        parent = f.solids["whole"]
        assert set(f.solids) == set(vhm.solids)
        for link in vhm.nesting:
            child = vhm.solids[link.child].solid
            fresh = ms.Fit(child.bases, child.topology).solid(parent.evaluate(link.parameters.reshape(-1, 3)),
                                                                 method="partitioned")
            assert np.abs(f.solids[link.child].control_points - fresh.control_points).max() < 1e-9, link.child

    def test_tessellation_is_the_solid(self, pulled):
        anim, frames = pulled
        f = frames[-1]
        direct = f.solids[anim.solid_id].evaluate(anim.tessellation.params)
        assert np.abs(f.positions - direct).max() < 1e-9
        assert f.positions.shape == (anim.tessellation.params.shape[0], 3)

    def test_fold_reports_agree_with_the_certificate(self, pulled):
        anim, frames = pulled
        for f in frames[::4]:
            full = f.solids[anim.solid_id].jacobian_certificate()
            assert f.folds is not None
            assert (f.folds.status == "positive") == (full.status == "positive")
        assert all(f.folds.spans_checked <= f.folds.spans_total for f in frames)
        assert set(frames[0].timings_ms) == {"network", "volume", "refit", "nested", "tessellation", "folds"}

    def test_a_fold_is_reported(self):
        solid = ms.cylinder(10.0, 60.0, shape=(4, 8, 8), degree=2)
        anim = ms.Animation(solid, stiffness=5.0, damping=0.05, nested=False)
        # one sample dragged deep through the solid and held there: the solid turns inside out near it
        i = np.ravel_multi_index((3, 2, 4), solid.shape)
        anim.move_samples([i], [anim.rest_samples[i] + [-20.0 * np.cos(np.pi / 2), -20.0, 0.0]])
        f = anim.step()
        full = f.solids[anim.solid_id].jacobian_certificate()
        assert full.status == "folded" and f.folded
        assert f.folds.folded_spans

    def test_axis_sample_moved_with_all_its_copies(self):
        solid = ms.cylinder(10.0, 60.0, shape=(4, 8, 8), degree=2)
        anim = ms.Animation(solid, check_folds=False, keep_volume=False)
        i = np.ravel_multi_index((0, 5, 3), solid.shape)      # an axis copy other than v index 0
        target = anim.rest_samples[i] + [1.5, 0.0, 0.0]
        anim.move_samples([i], [target])
        f = anim.step()
        at = [[0.0, v, anim.fit.sample_grid[2][3]] for v in (0.0, 0.3, 0.7)]
        assert np.abs(f.solids[anim.solid_id].evaluate(at) - target).max() < 1e-9

    def test_progress_and_bad_arguments(self):
        solid = ms.cylinder(10.0, 60.0, shape=(4, 8, 8), degree=2)
        anim = ms.Animation(solid, check_folds=False)
        msgs = []
        anim.run(3, progress=msgs.append)
        assert msgs[-1].startswith("frame 3/3")
        with pytest.raises(ms.ParameterError):
            anim.run(0)
        with pytest.raises(ms.ParameterError):
            anim.pull_insertion(1.0, steps=0)
        with pytest.raises(ms.ParameterError):
            ms.Animation(solid, dt=0.0)


class TestMaterial:
    def test_the_readme_pull_does_not_fold(self, vhm):
        """The README's example on the catalogue soleus: 5 mm over 50 frames, then 50 frames held. Units that
        resist strain alike keep the tapering insertion end from collapsing (uniform per-unit stiffness folded
        it near frame 30); every frame certified, and the last checked by the full certificate too."""
        anim = ms.Animation(vhm, nested=False)
        anim.pull_insertion(5.0, steps=50)
        frames = anim.run(100)
        assert not any(f.folded for f in frames)
        assert all(f.folds.status == "positive" for f in frames)
        assert frames[-1].solids["whole"].jacobian_certificate().status == "positive"

    def test_physical_mass_and_strain_scaled_units(self, vhm):
        anim = ms.Animation(vhm, nested=False, check_folds=False)
        net = anim.network
        # 1.06 g/cm^3 times the volume in cm^3, in grams, against the lumped masses in tonnes
        grams = 1.06 * anim.rest.volume() / 1000.0
        assert net.mass.sum() * 1e6 == pytest.approx(grams, rel=1e-12)
        assert 600.0 < grams < 900.0          # a soleus weighs a few hundred grams (the VHM's is 737 g here)
        # equal strains cost equal energy: k L^2 is the same for every unit
        kl2 = net.stiffness * net.rest_lengths ** 2
        assert np.allclose(kl2, kl2[0], rtol=1e-12)
        assert np.median(net.stiffness) == pytest.approx(50.0, rel=1e-3)

    def test_refuses_bad_input(self, vhm):
        with pytest.raises(ms.ParameterError, match="nested in 'whole'"):
            ms.Animation(vhm, solid_id="septum")
        with pytest.raises(ms.ParameterError, match="no solid 'nope'"):
            ms.Animation(vhm, solid_id="nope")
        solid = ms.cylinder(10.0, 60.0, shape=(4, 8, 8), degree=2)
        anim = ms.Animation(solid, check_folds=False)
        for call in (lambda: anim.pull_insertion(float("nan")), lambda: anim.pull_insertion(float("inf")),
                     lambda: anim.apply_force(anim.insertion, [np.nan, 0.0, 0.0])):
            with pytest.raises(ms.ParameterError):
                call()
        with pytest.raises(ms.ShapeError) as info:
            anim.move_samples([100], [[np.nan, 0.0, 0.0]])
        assert info.value.code == "SAMPLE_NOT_FINITE"
        with pytest.raises(ms.ParameterError):
            ms.Animation(solid, density=-1.0)
        with pytest.raises(ms.ParameterError):
            ms.Animation(solid, stiffness=[1.0, 2.0])
        # a lattice with a NaN is never certified positive
        cp = np.array(solid.control_points)
        cp[2, 3, 4, 0] = np.nan
        broken = ms.BSplineSolid.from_bases(solid.bases, cp, solid.topology)
        with pytest.raises(ms.ShapeError) as info:
            broken.jacobian_certificate()
        assert info.value.code == "CONTROL_POINT_NOT_FINITE"
        with pytest.raises(ms.ShapeError):
            ms.FoldMonitor(solid).check(broken)


def _cylinder_document(tmp_path):
    s = ms.cylinder(10.0, 60.0, shape=(4, 8, 8), degree=2)
    doc = tmp_path / "m.myosolid.json"
    ms.save(ms.Muscle(solids={"whole": ms.SolidRecord("whole", s, fibre_group="whole")}, nesting=[],
                      muscle={"name": "m"}, frame={"description": "test"}), doc)
    return s, doc


class TestAnimateCommand:
    def test_writes_a_time_sampled_stage(self, tmp_path, capsys):
        pytest.importorskip("pxr")
        from pxr import Usd
        s, doc = _cylinder_document(tmp_path)
        out = tmp_path / "m.usdc"
        assert main(["animate", str(doc), "--pull-insertion", "3", "--steps", "6", "--dt", "0.02",
                     "-o", str(out)]) == 0
        text = capsys.readouterr().out
        assert "frame 6/6" in text and "no frame folds" in text and "wrote" in text
        stage = Usd.Stage.Open(str(out))
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (1.0, 6.0, 50.0)
        prim = next(p for p in stage.Traverse() if p.GetName() == "whole")
        attr = prim.GetAttribute("myosolid:controlPoints")
        assert attr.GetTimeSamples() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
        last = np.array(attr.Get(6.0))
        rest = np.array(attr.Get(Usd.TimeCode.Default()))
        # the insertion ring (w = 1) moved 3 mm along the axis (+z), the origin ring (w = 0) stayed
        grid = last.reshape(*s.shape, 3) - rest.reshape(*s.shape, 3)
        assert np.abs(grid[:, :, 0]).max() < 1e-9
        assert np.allclose(grid[:, :, -1, 2], 3.0, atol=1e-9)

    def test_import_a_pose_of_the_sequence(self, tmp_path, capsys):
        pytest.importorskip("pxr")
        s, doc = _cylinder_document(tmp_path)
        stage = tmp_path / "m.usdc"
        assert main(["animate", str(doc), "--pull-insertion", "3", "--steps", "4", "-o", str(stage)]) == 0
        capsys.readouterr()
        assert main(["import", str(stage), "-o", str(tmp_path / "rest.myosolid.json")]) == 0
        assert "deformation sequence (4 time samples, 1 to 4); imported the rest pose" in capsys.readouterr().out
        assert main(["import", str(stage), "--time", "4", "-o", str(tmp_path / "t4.myosolid.json")]) == 0
        rest = ms.load(tmp_path / "rest.myosolid.json").solids["whole"].solid
        t4 = ms.load(tmp_path / "t4.myosolid.json").solids["whole"].solid
        assert np.array_equal(rest.control_points, s.control_points)
        # the last frame, recomputed independently of the file: the same animation run again
        anim = ms.Animation(s)
        anim.pull_insertion(3.0, steps=4)
        last = anim.run(4)[-1].solids[anim.solid_id]
        assert np.abs(t4.control_points - last.control_points).max() < 1e-12
        assert main(["import", str(stage), "--time", "9", "-o", str(tmp_path / "x.myosolid.json")]) == 2
        assert "run from 1 to 4" in capsys.readouterr().err
        assert not (tmp_path / "x.myosolid.json").exists()

    @pytest.mark.parametrize("argv, code", [
        (["--steps", "0"], "PARAMETER_INVALID"),
        (["--dt", "nan"], "PARAMETER_INVALID"),
        (["--pull-insertion", "1e9"], "PARAMETER_INVALID"),
    ])
    def test_bad_arguments(self, tmp_path, capsys, argv, code):
        s, doc = _cylinder_document(tmp_path)
        args = ["animate", str(doc), "--pull-insertion", "1", "-o", str(tmp_path / "o.usdc")]
        assert main(args + argv) == 2
        assert f"[{code}]" in capsys.readouterr().err
        assert not (tmp_path / "o.usdc").exists()

    def test_usage_errors_before_work(self, tmp_path, capsys):
        args = ["animate", str(VHM), "--pull-insertion", "1", "--steps", "2"]
        assert main(args + ["--solid", "nope", "-o", str(tmp_path / "o.usdc")]) == 2
        assert "[PARAMETER_INVALID]: --solid nope: no such solid" in capsys.readouterr().err
        assert main(args + ["--solid", "septum", "-o", str(tmp_path / "o.usdc")]) == 2
        assert "nested in whole" in capsys.readouterr().err
        (tmp_path / "a.usdc").mkdir()
        assert main(args + ["-o", str(tmp_path / "a.usdc")]) == 2
        assert "[FILE_UNWRITABLE]" in capsys.readouterr().err
        assert not (tmp_path / "o.usdc").exists()

    def test_help(self, capsys):
        with pytest.raises(SystemExit) as info:
            main(["animate", "--help"])
        assert info.value.code == 0
        assert "--pull-insertion" in capsys.readouterr().out
