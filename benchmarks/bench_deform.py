"""Deformation speed: interactive frames on the real muscle, volume projection, inversion.

Goals on the Visible Human Male catalogue soleus (3,960 samples, 12 nested compartments): the network step
(projective dynamics, one kept factorisation) >= 20x faster than a plain scipy backward-Euler step of the same
network (assemble the Jacobians and spsolve, every step; written here), both warm, from the same state, with
the distance of each to the converged implicit step printed; the whole frame (network step, volume kept, the
12 nested compartments, boundary tessellation at 32 x 32 per face) at >= 60 frames per second on one core; the
nested update per compartment <= 1x one whole-muscle refit.

Goals: volume-preserving projection to a relative volume error <= 1e-10 in <= 10 iterations and >= 10x
faster than scipy's SLSQP on the same problem (exact gradients, axis kept collapsed, both warm, medians of
the same number of runs); point inversion with recovered points within 1e-9 mm and >= 10x the throughput
of splinepy's `proximities`, both at tolerance 1e-12. Also reports the time per update of direct
manipulation (samples moved, refit, boundary re-tessellated) and of moving one control point, for a
10x12x10 solid with a 64x64 tessellation per face.
"""

from __future__ import annotations

import sys

from _common import Goals, arguments, header, median_time, single_thread

single_thread()

import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

import myosolid as ms  # noqa: E402


def scipy_backward_euler_step(net, dt):
    """One linearised backward-Euler step of the same network, as a scipy user writes it: the force Jacobians
    assembled from the units every step, then ``spsolve`` on the free rows (driven attachments where they are)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla
    a, b = net.units[:, 0], net.units[:, 1]
    x, v = net.x, net.v
    d = x[b] - x[a]
    ln = np.linalg.norm(d, axis=1)
    n = d / ln[:, None]
    nn = np.einsum("ei,ej->eij", n, n)
    eye = np.eye(3)[None]
    k, c, l0 = net.stiffness, net.damping, net.rest_lengths
    rel = np.einsum("ij,ij->i", v[b] - v[a], n)
    kx = k[:, None, None] * (nn + (1 - l0 / ln)[:, None, None] * (eye - nn))
    kx += (c * rel / ln)[:, None, None] * (eye - nn)
    kv = c[:, None, None] * nn
    r = np.arange(3)
    N = 3 * net.n_nodes

    def assemble(blocks):
        rows, cols, vals = [], [], []
        for p, q, sign in ((a, a, -1.0), (b, b, -1.0), (a, b, 1.0), (b, a, 1.0)):
            rows.append((3 * p[:, None, None] + r[None, :, None]).repeat(3, axis=2).ravel())
            cols.append((3 * q[:, None, None] + r[None, None, :]).repeat(3, axis=1).ravel())
            vals.append((sign * blocks).ravel())
        return sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(N, N))
    dfx, dfv = assemble(kx), assemble(kv)
    f = net.forces(x, v)
    A = (sp.diags(np.repeat(net.mass, 3)) - dt * dfv - dt * dt * dfx).tocsc()
    rhs = dt * (f.ravel() + dt * (dfx @ v.ravel()))
    free = np.repeat(~net.fixed, 3)
    dv = np.zeros(N)
    dv[free] = sla.spsolve(A[free][:, free], rhs[free])
    vn = (v.ravel() + dv).reshape(-1, 3)
    vn[net.fixed] = 0.0
    return x + dt * vn


def network_and_frames(goals) -> None:
    import copy
    from pathlib import Path
    vhm = ms.load(Path(__file__).parents[1] / "muscles/vhm-right-soleus/vhm-right-soleus.myosolid.json")
    whole = vhm.solids["whole"].solid
    print(f"VHM soleus: whole muscle {whole.shape} degree {whole.degree}, {len(vhm.nesting)} nested compartments")

    # --------------------------------------------------------------- network step
    anim = ms.Animation(vhm, check_folds=False)
    anim.pull_insertion(3.0, steps=20)
    anim.run(10)                          # a moving state (insertion being pulled, waves in the network)
    net = anim.network
    dt = anim.dt
    state = (net.x.copy(), net.v.copy())

    def ours():
        net.x, net.v = state[0].copy(), state[1].copy()
        net.step(dt)

    def theirs():
        return scipy_backward_euler_step(net, dt)

    t_ours = median_time(ours, repeat=15, number=3)
    t_scipy = median_time(theirs, repeat=5)
    net.x, net.v = state[0].copy(), state[1].copy()
    x_scipy = theirs()
    ref = copy.deepcopy(net)
    ref.step(dt, iterations=400)          # the converged implicit step
    net.x, net.v = state[0].copy(), state[1].copy()
    net.step(dt)
    free = ~net.fixed
    err_ours = np.abs(net.x - ref.x)[free].max()
    err_scipy = np.abs(x_scipy - ref.x)[free].max()
    moved = np.abs(ref.x - state[0])[free].max()
    print(f"network step ({net.n_nodes} nodes, {len(net.units)} units, dt {dt:g} s, medians, warm): myosolid "
          f"projective dynamics ({net.iterations} iterations, factorised {net.factorisations} time(s)) "
          f"{t_ours * 1e3:.2f} ms; scipy linearised backward Euler (assemble + spsolve) {t_scipy * 1e3:.1f} ms; "
          f"distance to the converged implicit step: myosolid {err_ours:.1e} mm, scipy {err_scipy:.1e} mm "
          f"(the step moves nodes by up to {moved:.1e} mm)")
    goals.check("network step vs scipy backward Euler", t_scipy / t_ours, 20.0)

    # ------------------------------------------------------------- whole frames
    frames = ms.Animation(vhm, check_folds=False)
    frames.pull_insertion(5.0, steps=60)
    frames.run(5)
    times = [sum(f.timings_ms.values()) for f in frames.run(60)]
    stages = {k: np.median([f.timings_ms[k] for f in frames.run(20)]) for k in frames.step().timings_ms}
    per_frame = float(np.median(times)) / 1e3
    print("whole frame (network step, volume kept, 12 compartments, tessellation 32 x 32 per face): median "
          f"{per_frame * 1e3:.2f} ms = {1.0 / per_frame:.0f} frames/s; stages (ms): "
          + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
    goals.check("whole frame rate", 1.0 / per_frame, 60.0, unit=" fps")
    checked = ms.Animation(vhm)
    checked.pull_insertion(5.0, steps=60)
    fr = checked.run(30)
    t_full = median_time(lambda: fr[-1].solids["whole"].jacobian_certificate(), repeat=3)
    print(f"fold check per frame (FoldMonitor, reported beside): median "
          f"{np.median([f.timings_ms['folds'] for f in fr]):.2f} ms, spans re-certified median "
          f"{int(np.median([f.folds.spans_checked for f in fr]))} of {fr[0].folds.spans_total}; all frames "
          f"{'positive' if all(f.folds.status == 'positive' for f in fr) else 'NOT all positive'}; the full "
          f"certificate of one solid {t_full * 1e3:.0f} ms")

    # -------------------------------------------------------- nested vs refit
    nest = frames.nesting
    parent = {"whole": fr[-1].solids["whole"]}
    t_nest = median_time(lambda: nest.update(parent), repeat=15, number=3)
    fit, samples = frames.fit, frames.network.sample_points()
    t_refit = median_time(lambda: fit.solid(samples), repeat=15, number=20)
    per = t_nest / len(vhm.nesting)
    n_child = sum(link.parameters.reshape(-1, 3).shape[0] for link in vhm.nesting)
    print(f"nested update (kept tables and fits): {len(vhm.nesting)} compartments ({n_child} samples) in "
          f"{t_nest * 1e3:.2f} ms, {per * 1e3:.3f} ms per compartment; one whole-muscle refit ({fit.n_samples} "
          f"samples, kept factors) {t_refit * 1e3:.3f} ms; per sample: nested {t_nest / n_child * 1e9:.0f} ns, "
          f"refit {t_refit / fit.n_samples * 1e9:.0f} ns")
    goals.check("nested update per compartment vs one whole-muscle refit", per / t_refit, 1.0, higher_is_better=False)


def main() -> int:
    arguments(__doc__)
    header("Myosolid deformation benchmark", ["myosolid", "numpy", "scipy", "splinepy"])
    goals = Goals()
    network_and_frames(goals)
    print("\n10x12x10 cubic solid")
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
