"""Deformation speed (issue: deformation, nesting, fibres).

Goals: volume-preserving projection to a relative volume error <= 1e-10 in <= 10 iterations and >= 10x
faster than scipy's SLSQP on the same problem (exact gradients, axis kept collapsed, both warm, medians of
the same number of runs); point inversion with recovered points within 1e-9 mm and >= 10x the throughput
of splinepy's `proximities`, both at tolerance 1e-12. Also reports the time per update of direct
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
    target = solid.volume()
    nu, nv, nw = solid.shape

    # The same problem for SLSQP: min 0.5 ||C - C0||^2 subject to V(C) = target with the cylinder's axis
    # (u = 0 layer) kept collapsed, as preserve_volume keeps it. SLSQP gets the exact gradients that
    # preserve_volume uses (objective, and volume_gradient for the constraint), no finite differences.
    # The axis tie is imposed by substitution: one variable point per w, scaled by sqrt(n_v) so the
    # objective stays 0.5 |y - y0|^2 (an unscaled substitution ran into SLSQP's 200-iteration limit).
    # Passing the ties as 330 linear equality constraints instead gives the same solution at about
    # 8x the time per run (measured once at ~100 s), so the substitution is the fair form.
    root = np.sqrt(nv)

    def expand(y):
        axis = np.broadcast_to(y[:nw * 3].reshape(1, 1, nw, 3) / root, (1, nv, nw, 3))
        return np.concatenate([axis, y[nw * 3:].reshape(nu - 1, nv, nw, 3)])

    def reduce(g):  # chain rule through expand
        return np.concatenate([g[0].sum(axis=0).ravel() / root, g[1:].ravel()])

    y0 = np.concatenate([root * cp[0, 0].ravel(), cp[1:].ravel()])
    assert np.abs(expand(y0) - cp).max() <= 1e-12 * np.abs(cp).max()

    def vol(y):
        return solid.with_control_points(expand(y)).volume()

    def vol_grad(y):
        return reduce(solid.with_control_points(expand(y)).volume_gradient())

    def slsqp():
        return minimize(lambda y: 0.5 * np.sum((y - y0) ** 2), y0, jac=lambda y: y - y0, method="SLSQP",
                        constraints=[{"type": "eq", "fun": lambda y: vol(y) - target, "jac": vol_grad}],
                        options={"ftol": 1e-15, "maxiter": 200})

    # both warm (one untimed run each first: preserve_volume above, SLSQP here), then medians of the same
    # number of timed runs (SLSQP takes ~15 s a run)
    reps = 3
    res = slsqp()
    assert res.success, res.message
    t_ours = median_time(lambda: ms.preserve_volume(solid, cp), repeat=reps, warmup=0)
    t_slsqp = median_time(slsqp, repeat=reps, warmup=0)
    x_slsqp = expand(res.x)
    rel_slsqp = abs(vol(res.x) - target) / target
    print(f"volume projection after a 20 % stretch, axis kept collapsed, medians of {reps} warm runs each: "
          f"myosolid {info.iterations} iterations, relative error {info.relative_error:.1e}, {t_ours * 1e3:.1f} ms; "
          f"scipy SLSQP (exact gradients) {res.nit} iterations, relative error {rel_slsqp:.1e}, "
          f"{t_slsqp * 1e3:.0f} ms; objective myosolid {0.5 * np.sum((out.control_points - cp) ** 2):.9g} vs "
          f"SLSQP {0.5 * np.sum((x_slsqp - cp) ** 2):.9g}; max difference of the lattices "
          f"{np.abs(out.control_points - x_slsqp).max():.1e} mm")
    goals.check("volume error after projection", info.relative_error, 1e-10, unit="", higher_is_better=False)
    goals.check("projection iterations", info.iterations, 10, unit="", higher_is_better=False)
    goals.check("projection vs scipy SLSQP", t_slsqp / t_ours, 10.0)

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
    # the same tolerance for both (1e-12; myosolid's default is 1e-10): myosolid's is the distance |x(p) - q|
    # in mm, splinepy's applies to its distance and Newton residual; the accuracy reached is printed for each
    tol = 1e-12
    box.invert(x[:10], tol=tol)
    q, ok = box.invert(x, tol=tol)
    err = np.abs(box.evaluate(q) - x).max()
    t_inv = median_time(lambda: box.with_control_points(bcp).invert(x, tol=tol), repeat=5)  # tree built each time
    kw = dict(initial_guess_sample_resolutions=[20, 24, 20], tolerance=tol, nthreads=1)  # tree planted each call
    import logging
    logging.getLogger("splinepy").setLevel(logging.ERROR)  # its "not converged" warning: counted and printed below
    verbose = sp.proximities(x, **kw, return_verbose=True)
    res_sp, norm_sp = verbose[0], verbose[4]  # parameters, Newton residual
    err_sp = np.abs(sp.evaluate(res_sp) - x).max()
    t_sp = median_time(lambda: sp.proximities(x, **kw), repeat=5)
    print(f"inversion of 20,000 points, tolerance {tol:g} for both (medians of 5 warm runs): myosolid "
          f"{len(x) / t_inv:.0f} points/s ({ok.mean() * 100:.2f} % converged, max error {err:.1e} mm); splinepy "
          f"proximities {len(x) / t_sp:.0f} points/s (max error {err_sp:.1e} mm; its Newton residual above the "
          f"tolerance at {np.mean(norm_sp > tol) * 100:.1f} % of the points)")
    goals.check("inversion error", err, 1e-9, unit=" mm", higher_is_better=False)
    goals.check("inversion throughput vs splinepy", t_sp / t_inv, 10.0)
    return goals.finish()


if __name__ == "__main__":
    sys.exit(main())
