"""Deformation speed (issue: deformation, nesting, fibres).

Goals: volume-preserving projection to a relative volume error <= 1e-10 in <= 10 iterations and >= 10x
faster than scipy's SLSQP on the same problem; point inversion with recovered points within 1e-9 mm and
>= 10x the throughput of splinepy's `proximities`. Also reports the time per update of direct
manipulation (samples moved, refit, boundary re-tessellated) and of moving one control point, for a
10x12x10 solid with a 64x64 tessellation per face.
"""

from __future__ import annotations

import sys

from _common import Goals, header, median_time, single_thread

single_thread()

import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

import myosolid as ms  # noqa: E402


def main() -> int:
    header("Myosolid deformation benchmark: 10x12x10 cubic solid", ["myosolid", "numpy", "scipy", "splinepy"])
    goals = Goals()
    rng = np.random.default_rng(0)
    solid = ms.cylinder(20.0, 200.0, shape=(10, 12, 10), degree=3)

    # ------------------------------------------------------- direct manipulation
    fit = ms.Fit.for_solid(solid)
    samples = solid.evaluate(fit.sample_parameters)
    tess = ms.BoundaryTessellation(solid, (64, 64, 64))
    _ = tess.basis_table

    def manipulate():
        moved = samples + rng.normal(scale=0.2, size=samples.shape) * (fit.sample_parameters[:, :1] > 0)
        tess.retessellate(fit.refit(moved))

    t_manip = median_time(manipulate, repeat=21, number=5)
    base = tess.control_points[9, 3, 4].copy()
    t_one = median_time(lambda: tess.move_control_point((9, 3, 4), base + rng.normal(size=3)), repeat=21, number=50)
    print(f"direct manipulation (all samples moved, refit, {tess.params.shape[0]} vertices re-tessellated): "
          f"{t_manip * 1e3:.2f} ms per update; one control point moved, incremental: {t_one * 1e6:.1f} us")

    # ---------------------------------------------------------- volume projection
    cp = np.array(solid.control_points)
    cp[..., 2] *= 1.2
    out, info = ms.preserve_volume(solid, cp, full_output=True)
    t_ours = median_time(lambda: ms.preserve_volume(solid, cp), repeat=9)
    target = solid.volume()
    c1 = cp.ravel()
    free = np.ones(solid.shape, dtype=bool)

    def vol(x):
        return solid.with_control_points(x.reshape(cp.shape)).volume()

    def grad(x):
        return solid.with_control_points(x.reshape(cp.shape)).volume_gradient().ravel()

    def slsqp():
        # the same problem; SLSQP gets the exact gradient too (the axis is tied by an equality on each copy)
        return minimize(lambda x: 0.5 * np.sum((x - c1) ** 2), c1, jac=lambda x: x - c1, method="SLSQP",
                        constraints=[{"type": "eq", "fun": lambda x: vol(x) - target, "jac": grad}],
                        options={"ftol": 1e-15, "maxiter": 200})

    import time
    t = time.perf_counter()
    res = slsqp()  # one run: it takes tens of seconds
    t_slsqp = time.perf_counter() - t
    rel_slsqp = abs(vol(res.x) - target) / target
    print(f"volume projection after a 20 % stretch: myosolid {info.iterations} iterations, relative error "
          f"{info.relative_error:.1e}, {t_ours * 1e3:.1f} ms; scipy SLSQP {res.nit} iterations, relative error "
          f"{rel_slsqp:.1e}, {t_slsqp * 1e3:.0f} ms; objective myosolid "
          f"{0.5 * np.sum((out.control_points.ravel() - c1) ** 2):.6g} vs SLSQP {res.fun:.6g}")
    goals.check("volume error after projection", info.relative_error, 1e-10, unit="", higher_is_better=False)
    goals.check("projection iterations", info.iterations, 10, unit="", higher_is_better=False)
    goals.check("projection vs scipy SLSQP", t_slsqp / t_ours, 10.0)
    del free

    # ------------------------------------------------------------------ inversion
    import splinepy
    box = ms.box((40.0, 30.0, 200.0), shape=(10, 12, 10), degree=3)
    bcp = box.control_points + rng.normal(scale=0.3, size=box.control_points.shape)
    box = box.with_control_points(bcp)
    sp = splinepy.BSpline(degrees=list(box.degree), knot_vectors=[b.knots.tolist() for b in box.bases],
                          control_points=bcp.transpose(2, 1, 0, 3).reshape(-1, 3))  # u fastest
    p = rng.random((20000, 3))
    x = box.evaluate(p)
    assert np.abs(sp.evaluate(p) - x).max() < 1e-9, "splinepy disagrees"
    box.invert(x[:10])
    q, ok = box.invert(x)
    err = np.abs(box.evaluate(q) - x).max()
    t_inv = median_time(lambda: box.with_control_points(bcp).invert(x), repeat=5)  # tree built each time
    res_sp = sp.proximities(x, initial_guess_sample_resolutions=[20, 24, 20], tolerance=1e-12, nthreads=1)
    err_sp = np.abs(sp.evaluate(res_sp) - x).max()
    t_sp = median_time(lambda: sp.proximities(x, initial_guess_sample_resolutions=[20, 24, 20], tolerance=1e-12,
                                              nthreads=1), repeat=3)
    print(f"inversion of 20,000 points: myosolid {len(x) / t_inv:.0f} points/s ({ok.mean() * 100:.2f} % "
          f"converged, max error {err:.1e} mm); splinepy proximities {len(x) / t_sp:.0f} points/s "
          f"(max error {err_sp:.1e} mm)")
    goals.check("inversion error", err, 1e-9, unit=" mm", higher_is_better=False)
    goals.check("inversion throughput vs splinepy", t_sp / t_inv, 10.0)
    return goals.finish()


if __name__ == "__main__":
    sys.exit(main())
