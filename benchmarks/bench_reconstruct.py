"""Reconstruction speed and accuracy (issue: reconstruction).

Goals: re-fit after moving all samples of a 10x12x10 cylinder solid in <= 0.5 ms (median) and, with the
factorised `Fit` built beforehand, at least 2x faster than splipy's interpolation of a box lattice of the
same size; a whole `reconstruct`
(slicing, CVSF, fit, report) under 10 s on one core. Also prints how accuracy trades against
lattice size on the real Visible Human meshes (10 mm contours).

Two rows are timed against splipy, which rebuilds and inverts its collocation matrices on every call:
re-fit with a pre-built factorised `Fit` (direct manipulation and simulation, the paper's interactive
use: the samples move, the lattice stays) carries the goal; build + re-fit (one-off fitting, the work
splipy's `interpolate` does each call) is printed beside it with its ratio, without a goal.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _common import Goals, header, median_time, single_thread

single_thread()

import numpy as np  # noqa: E402

import myosolid as ms  # noqa: E402
from myosolid._fit import Fit  # noqa: E402

SOURCES = Path(__file__).resolve().parents[1] / "muscles" / "sources"
MESHES = {
    "VHF soleus": SOURCES / "visible-human-du-soleus" / "VHF_Right_Muscle_Soleus_smooth.stl.xz",
    "VHM soleus": SOURCES / "visible-human-du-soleus" / "VHM_Right_Muscle_Soleus_smooth.stl.xz",
    "VHM medial gastrocnemius": SOURCES / "visible-human-du-leg" / "VHM_Right_Muscle_GastrocnemiusMedial_smooth.stl.xz",
    "VHM tibialis anterior": SOURCES / "visible-human-du-leg" / "VHM_Right_Muscle_TibialisAnterior_smooth.stl.xz",
}


def main() -> int:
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

    print("\nwhole reconstruct from 10 mm contours (slicing, CVSF, fit, report with 20,000 points a side):")
    worst = 0.0
    for name in ("VHM soleus", "VHF soleus"):
        t = time.perf_counter()
        try:
            rec = ms.reconstruct_mesh(MESHES[name], spacing=10.0)
            outcome = f"solid {'x'.join(map(str, rec.solid.shape))}"
        except ms.ReconstructionError as exc:
            outcome = f"refused [{exc.code}]"
        dt = time.perf_counter() - t
        worst = max(worst, dt)
        print(f"  {name}: {dt:.2f} s, {outcome}")
    goals.check("whole reconstruct time", worst, 10.0, unit=" s", higher_is_better=False)

    print("\naccuracy against lattice size (10 mm contours; distance both ways, mm):")
    print("| muscle | lattice | control points | mean | p95 | max | volume | mid-plane area (median) | det J |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name in ("VHF soleus", "VHM medial gastrocnemius", "VHM tibialis anterior"):
        stack = ms.slice_mesh(ms.read_mesh(MESHES[name]), 10.0)
        k = len(stack.contours)
        for shape in ((4, 16, k // 2 + 2), (4, 16, k + 1), (4, 24, k + 1), (4, 32, k + 1), (6, 24, 2 * k)):
            try:
                rec = ms.reconstruct_mesh(MESHES[name], spacing=10.0, shape=shape, n_surface=5000)
            except ms.ReconstructionError as exc:
                print(f"| {name} | {'x'.join(map(str, shape))} | - | refused [{exc.code}] | | | | | |")
                continue
            r = rec.report
            d = r["surface_distance"]["both"]
            print(f"| {name} | {'x'.join(map(str, shape))} | {rec.solid.n_control_points} | {d['mean_mm']:.3f} | "
                  f"{d['p95_mm']:.3f} | {d['max_mm']:.2f} | {100 * r['volume']['relative_error']:+.2f} % | "
                  f"{100 * r['mid_plane_areas']['median_relative_error']:.2f} % | {r['jacobian']['status']} |")
    return goals.finish()


if __name__ == "__main__":
    sys.exit(main())
