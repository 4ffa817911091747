"""Reconstruction speed and accuracy (issue: reconstruction).

Goals: re-fit after moving all samples of a 10x12x10 cylinder solid in <= 0.5 ms (median) and, with the
factorised `Fit` built beforehand, at least 2x faster than splipy's interpolation of a box lattice of the
same size. Per bundled muscle, from 10 mm contours at the default tolerance (the lattice chosen by
`reconstruct --tolerance`): mean two-sided surface distance <= 0.2 mm, p95 <= 0.6 mm, volume within
0.5 %, det J positive, the whole reconstruction (slicing, lattice search, CVSF, fit, report) under 15 s on
one core, at least the accuracy of a quadratic loft with 32 points a ring through the same contours, and,
at equal accuracy, fewer control points than that loft has points. The loft (``tests/loft_oracle.py``) is
built here from scipy; "equal accuracy" is the fewest ring points on the same contour planes whose solid
is at least as close to the mesh as the loft, mean and p95 both, measured by the same routine. The
solid's surface is its outer shell (``n_v x n_w`` control points, the loft's counterpart); the whole
lattice is printed beside it. Without a frame the origin is the low end (w = 0 at the bottom), which gives
the same solid as the high end, reversed.

Two rows are timed against splipy, which rebuilds and inverts its collocation matrices on every call:
re-fit with a pre-built factorised `Fit` (direct manipulation and simulation, the paper's interactive
use: the samples move, the lattice stays) carries the goal; build + re-fit (one-off fitting, the work
splipy's `interpolate` does each call) is printed beside it with its ratio, without a goal.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _common import Goals, arguments, header, median_time, single_thread

single_thread()

import numpy as np  # noqa: E402

import myosolid as ms  # noqa: E402
from myosolid._fit import Fit  # noqa: E402
from myosolid._reconstruct import LatticeChoice, _fit_chosen, closest_points, sample_mesh  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.loft_oracle import loft_mesh  # noqa: E402

SOURCES = Path(__file__).resolve().parents[1] / "muscles" / "sources"
MESHES = {
    "VHF soleus": SOURCES / "visible-human-du-soleus" / "VHF_Right_Muscle_Soleus_smooth.stl.xz",
    "VHM soleus": SOURCES / "visible-human-du-soleus" / "VHM_Right_Muscle_Soleus_smooth.stl.xz",
    "VHM medial gastrocnemius": SOURCES / "visible-human-du-leg" / "VHM_Right_Muscle_GastrocnemiusMedial_smooth.stl.xz",
    "VHM tibialis anterior": SOURCES / "visible-human-du-leg" / "VHM_Right_Muscle_TibialisAnterior_smooth.stl.xz",
    "BodyParts3D soleus": SOURCES / "bodyparts3d-soleus" / "FMA22558.stl.xz",
}


def two_sided(surface, mesh, n: int = 20000) -> tuple[float, float]:
    """Mean and p95 of the two-sided distance, points uniform by area on each side, exact closest points."""
    a, b = sample_mesh(surface, n, 0), sample_mesh(mesh, n, 1)
    d = np.concatenate([closest_points(mesh, a)[1], closest_points(surface, b)[1]])
    return float(d.mean()), float(np.percentile(d, 95))


def solid_surface(solid):
    return solid.boundary_mesh((4, 8 * solid.shape[1], 8 * solid.shape[2]))


def equal_accuracy(mesh, rec, target) -> tuple[int, float, float, str] | None:
    """The fewest ring points (step 2) on the reconstruction's contour planes whose solid is at least as close
    to the mesh as ``target`` (mean, p95): (shell points, mean, p95, "rings x planes", the planes including any
    a fold repair inserted); None if 64 do not reach it."""
    for n_v in range(16, 66, 2):
        choice = LatticeChoice(n_v, [float(h) for h in rec.stack.heights], list(rec.stack.contours), [], [], True)
        solid = _fit_chosen(mesh, rec.stack, choice, rec.solid.degree, lambda m: None)[0]
        m, p = two_sided(solid_surface(solid), mesh)
        if m <= target[0] and p <= target[1]:
            return n_v * len(choice.heights), m, p, f"{n_v}x{len(choice.heights)}"
    return None


def main() -> int:
    arguments(__doc__)
    header("Myosolid reconstruction benchmark", ["myosolid", "numpy", "scipy", "trimesh", "splipy"])
    goals = Goals()
    import splipy
    import splipy.volume_factory as vf

    rng = np.random.default_rng(0)
    cyl = ms.cylinder(20.0, 200.0, shape=(10, 12, 10), degree=3)
    fit = Fit.for_solid(cyl)
    samples = cyl.evaluate(fit.sample_parameters)
    moved = samples + rng.normal(scale=0.5, size=samples.shape)
    moved.reshape(10, 12, 10, 3)[0] = moved.reshape(10, 12, 10, 3)[0, :1]
    t_refit = median_time(lambda: fit.refit(moved), repeat=51, number=20)
    t_build = median_time(lambda: Fit.for_solid(cyl), repeat=5)
    box = ms.box((40.0, 30.0, 200.0), shape=(10, 12, 10), degree=3)
    bases = [splipy.BSplineBasis(order=4, knots=b.knots) for b in box.bases]
    gfit = Fit.for_solid(box)
    pts = box.evaluate(gfit.sample_parameters).reshape(10, 12, 10, 3)
    u = list(gfit.sample_grid)
    vol = vf.interpolate(pts, bases, u)
    agree = np.abs(vol(*u) - box.evaluate_grid(*u)).max()
    t_splipy = median_time(lambda: vf.interpolate(pts, bases, u), repeat=51, number=5)
    t_box = median_time(lambda: gfit.refit(pts), repeat=51, number=20)
    t_box_build = median_time(lambda: Fit.for_solid(box).refit(pts), repeat=11)
    t_part = median_time(lambda: fit.refit(moved, method="partitioned"), repeat=21, number=10)
    print(f"re-fit 10x12x10 cylinder with the kept factors: {t_refit * 1e3:.3f} ms (the partitioned sequence of "
          f"the method, same result: {t_part * 1e3:.3f} ms); first build of the factorisation {t_build * 1e3:.1f} ms")
    print(f"box lattice 10x12x10 (agreement with splipy {agree:.1e} mm), splipy interpolate {t_splipy * 1e3:.3f} ms "
          "per call (it builds and inverts its collocation matrices each call):")
    print(f"  myosolid re-fit with a pre-built factorised Fit: {t_box * 1e3:.3f} ms = {t_splipy / t_box:.3g}x "
          "splipy  <- the paper's use (direct manipulation, simulation: samples move, lattice fixed); goal row")
    print(f"  myosolid build + re-fit (one-off fitting, the same work as splipy's call): {t_box_build * 1e3:.3f} ms "
          f"= {t_splipy / t_box_build:.3g}x splipy ({t_box_build / t_splipy:.3g}x slower); no goal")
    goals.check("cylinder re-fit time", t_refit * 1e3, 0.5, unit=" ms", higher_is_better=False)
    goals.check("re-fit with pre-built Fit vs splipy interpolation (box)", t_splipy / t_box, 2.0)

    print("\nper muscle, 10 mm contours, default tolerance "
          f"({ms.DEFAULT_TOLERANCE_MM} mm p95); distances both ways in mm; the loft through the same contours:")
    print("| muscle | lattice | shell / all control points | planes (inserted) | mean | p95 | volume | det J | time "
          "| loft 32: points, mean, p95 | equal accuracy: shell points, mean, p95 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    rows = []
    for name, path in MESHES.items():
        mesh = ms.read_mesh(path)
        t = time.perf_counter()
        try:
            rec = ms.reconstruct_mesh(mesh, spacing=10.0)
        except ms.ReconstructionError as exc:
            print(f"| {name} | refused [{exc.code}] | | | | | | | {time.perf_counter() - t:.1f} s | | |")
            rows.append((name, None))
            continue
        dt = time.perf_counter() - t
        r = rec.report
        d = r["surface_distance"]["both"]
        lat = r["parameters"]["lattice"]
        loft = loft_mesh(rec.stack.contours, rec.stack.heights, rec.stack.axis, n=32)
        loft_points = 32 * len(rec.stack.heights)
        lm, lp = two_sided(loft, mesh)
        sm, sp = two_sided(solid_surface(rec.solid), mesh)
        eq = equal_accuracy(mesh, rec, (lm, lp))
        eq_text = "not reached" if eq is None else f"{eq[0]} ({eq[3]}), {eq[1]:.3f}, {eq[2]:.3f}"
        print(f"| {name} | {'x'.join(map(str, rec.solid.shape))} | {lat['shell_control_points']} / "
              f"{rec.solid.n_control_points} | {lat['planes']} ({len(lat['inserted_planes_mm'])}) | "
              f"{d['mean_mm']:.3f} | {d['p95_mm']:.3f} | {100 * r['volume']['relative_error']:+.2f} % | "
              f"{r['jacobian']['status']} | {dt:.1f} s | {loft_points}, {lm:.3f}, {lp:.3f} | {eq_text} |")
        rows.append((name, (d, r, dt, (sm, sp), (lm, lp), loft_points, eq)))
    for name, row in rows:
        if row is None:
            goals.check(f"{name}: reconstructs (1 = yes)", 0.0, 1.0)
            continue
        d, r, dt, (sm, sp), (lm, lp), loft_points, eq = row
        goals.check(f"{name}: mean distance", d["mean_mm"], 0.2, unit=" mm", higher_is_better=False)
        goals.check(f"{name}: p95 distance", d["p95_mm"], 0.6, unit=" mm", higher_is_better=False)
        goals.check(f"{name}: |volume error|", 100 * abs(r["volume"]["relative_error"]), 0.5, unit=" %",
                    higher_is_better=False)
        goals.check(f"{name}: det J positive (1 = yes)", float(r["jacobian"]["status"] == "positive"), 1.0)
        goals.check(f"{name}: reconstruction time", dt, 15.0, unit=" s", higher_is_better=False)
        goals.check(f"{name}: loft mean / solid mean", lm / sm, 1.0)
        goals.check(f"{name}: loft p95 / solid p95", lp / sp, 1.0)
        goals.check(f"{name}: loft points / shell control points at equal accuracy",
                    0.0 if eq is None else loft_points / eq[0], 1.0)
        goals.check(f"{name}: loft points less shell control points at equal accuracy (fewer)",
                    0.0 if eq is None else float(loft_points - eq[0]), 1.0, unit=" points")
    return goals.finish()


if __name__ == "__main__":
    sys.exit(main())
