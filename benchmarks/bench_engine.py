"""Engine speed against scipy NdBSpline, splipy and geomdl on a cubic 10x12x10 solid (issue: foundation).

Every peer is first checked to agree with Myosolid on the same parameters; then
each operation is timed in this one process and reported as a ratio.
"""

from __future__ import annotations

import sys

from _common import Goals, arguments, header, median_time, single_thread

single_thread()

import numpy as np  # noqa: E402
from scipy.interpolate import NdBSpline  # noqa: E402

import myosolid as ms  # noqa: E402


def lattice_solid(rng):
    shape, p = (10, 12, 10), 3
    knots = [ms.uniform_knots(n, p) for n in shape]
    g = np.stack(np.meshgrid(*[np.linspace(0, 1, n) for n in shape], indexing="ij"), -1)
    cp = g * [40.0, 30.0, 200.0] + rng.normal(scale=0.5, size=(*shape, 3))
    return ms.BSplineSolid(p, knots, cp, topology="box")


def splipy_volume(solid):
    import splipy
    bases = [splipy.BSplineBasis(order=b.degree + 1, knots=b.knots) for b in solid.bases]
    # splipy flattens control points with u fastest (Fortran order)
    cp = solid.control_points.transpose(2, 1, 0, 3).reshape(-1, 3)
    return splipy.Volume(*bases, controlpoints=cp)


def geomdl_volume(solid):
    from geomdl import BSpline
    vol = BSpline.Volume()
    vol.degree_u, vol.degree_v, vol.degree_w = solid.degree
    nu, nv, nw = solid.shape
    vol.ctrlpts_size_u, vol.ctrlpts_size_v, vol.ctrlpts_size_w = nu, nv, nw
    # geomdl: v fastest, then u, then w
    vol.ctrlpts = solid.control_points.transpose(2, 0, 1, 3).reshape(-1, 3).tolist()
    vol.knotvector_u, vol.knotvector_v, vol.knotvector_w = (b.knots.tolist() for b in solid.bases)
    return vol


def main() -> int:
    arguments(__doc__)
    header("Myosolid engine benchmark: cubic 10x12x10 solid",
           ["myosolid", "numpy", "scipy", "numba", "splipy", "geomdl"])
    rng = np.random.default_rng(0)
    solid = lattice_solid(rng)
    goals = Goals()
    x = rng.random((100_000, 3))
    spl = NdBSpline(tuple(b.unrolled_knots for b in solid.bases), solid.control_points, 3)

    # ---------------------------------------------------------------- agreement
    ours = solid.evaluate(x)
    err_scipy = np.abs(spl(x) - ours).max()
    sp = splipy_volume(solid)
    u, v, w = rng.random(9), rng.random(10), rng.random(11)
    err_splipy = np.abs(sp(u, v, w) - solid.evaluate_grid(u, v, w)).max()
    gd = geomdl_volume(solid)
    xs = x[:2000]
    err_geomdl = np.abs(np.array(gd.evaluate_list(xs.tolist())) - ours[:2000]).max()
    print(f"agreement (max abs, mm): scipy {err_scipy:.2e}, splipy {err_splipy:.2e}, geomdl {err_geomdl:.2e}")
    assert max(err_scipy, err_splipy, err_geomdl) < 1e-9, "peers disagree: timings would be meaningless"
    print(f"exact volume agreement: myosolid {solid.volume():.12g} mm^3, splipy {sp.volume():.12g} mm^3\n")

    # ------------------------------------------------------- scattered evaluation
    t_ours = median_time(lambda: solid.evaluate(x))
    t_scipy = median_time(lambda: spl(x))
    # geomdl evaluates in pure Python (7-10 s per 100k points, times 4 runs): measured on a subset, as a rate
    t_geomdl = median_time(lambda: gd.evaluate_list(xs.tolist()), repeat=3)
    print(f"scattered evaluation, 100k points: myosolid {x.shape[0] / t_ours / 1e6:.2f} Mpts/s, "
          f"scipy NdBSpline {x.shape[0] / t_scipy / 1e6:.2f}; geomdl {xs.shape[0] / t_geomdl / 1e6:.4f} Mpts/s "
          f"(measured on {xs.shape[0]:,} of the points, median of 3, scaled per point: a rate, not a 100k run)")
    goals.check("scattered evaluation vs scipy", t_scipy / t_ours, 2.0)

    # ------------------------------------------------------------------- Jacobian
    t_jac = median_time(lambda: solid.jacobian(x))
    t_jac_scipy = median_time(lambda: [spl(x, nu=nu) for nu in ((1, 0, 0), (0, 1, 0), (0, 0, 1))])
    jac_err = max(np.abs(spl(x[:1000], nu=nu) - solid.jacobian(x[:1000])[:, :, a]).max()
                  for a, nu in enumerate(((1, 0, 0), (0, 1, 0), (0, 0, 1))))
    print(f"Jacobian, 100k points: myosolid {x.shape[0] / t_jac / 1e6:.2f} Mpts/s (one call), scipy "
          f"{x.shape[0] / t_jac_scipy / 1e6:.2f} (NdBSpline has no Jacobian call: three calls, nu=(1,0,0), "
          f"(0,1,0), (0,0,1), timed together; agreement {jac_err:.1e})")
    goals.check("Jacobian vs scipy", t_jac_scipy / t_jac, 2.0)

    # ----------------------------------------------------------------------- grid
    g = np.linspace(0, 1, 64)
    t_grid = median_time(lambda: solid.evaluate_grid(g, g, g))
    t_grid_splipy = median_time(lambda: sp(g, g, g))
    print(f"64^3 grid: myosolid {64 ** 3 / t_grid / 1e6:.1f} Mpts/s, splipy {64 ** 3 / t_grid_splipy / 1e6:.1f}")
    goals.check("64^3 grid vs splipy", t_grid_splipy / t_grid, 1.0)

    # --------------------------------------------------------------------- volume
    # The Gauss rule and its basis tables are cached on each BSplineBasis, and with_control_points shares
    # the bases: a new solid with the same lattice (every step of preserve_volume, of a deformation loop)
    # reuses the rule. "Fresh" builds new bases, so the rule and tables are computed again, as splipy's
    # volume() does on every call (it caches nothing).
    def cached_volume():
        return solid.with_control_points(solid.control_points).volume()

    knots = [b.knots for b in solid.bases]

    def fresh_volume():
        return ms.BSplineSolid(solid.degree, knots, solid.control_points, topology=solid.topology).volume()

    assert abs(fresh_volume() - solid.volume()) <= 1e-9 * solid.volume()
    t_vol = median_time(cached_volume)
    t_vol_fresh = median_time(fresh_volume)
    t_vol_splipy = median_time(sp.volume)
    print(f"exact volume: myosolid {t_vol * 1e3:.2f} ms with the cached rule (same bases: the deformation loop; "
          f"goal row), {t_vol_fresh * 1e3:.2f} ms fresh (new bases: rule and tables built); splipy "
          f"{t_vol_splipy * 1e3:.2f} ms (builds its rule every call); ratios {t_vol_splipy / t_vol:.3g}x cached, "
          f"{t_vol_splipy / t_vol_fresh:.3g}x fresh")
    goals.check("exact volume, cached rule, vs splipy (speed ratio)", t_vol_splipy / t_vol, 1.0)

    # --------------------------------------------------------- incremental update
    cyl = ms.cylinder(20.0, 200.0, shape=(10, 12, 10), degree=3)
    tess = ms.BoundaryTessellation(cyl, (64, 64, 64))
    _ = tess.basis_table
    idx = (9, 5, 4)
    base = tess.control_points[idx].copy()
    state = {"k": 0}

    def move_one():
        state["k"] += 1
        tess.move_control_point(idx, base + (0.1 * (state["k"] % 7), 0.0, 0.0))

    t_inc = median_time(move_one, repeat=15, number=20)
    t_full = median_time(lambda: tess.retessellate(), repeat=15, number=5)
    t_scratch = median_time(lambda: ms.BoundaryTessellation(cyl, (64, 64, 64)), repeat=5)
    print(f"move one control point, 64x64 per face ({tess.params.shape[0]} vertices): incremental "
          f"{t_inc * 1e6:.1f} us, full re-evaluation through the same tables {t_full * 1e6:.1f} us, "
          f"tessellation from scratch {t_scratch * 1e3:.2f} ms")
    goals.check("incremental update vs full re-tessellation", t_full / t_inc, 20.0)

    # ------------------------------------------------------------- 200-solid scene
    scene_tess = ms.BoundaryTessellation(cyl, (32, 32, 32))
    stack = cyl.control_points + rng.normal(scale=0.2, size=(200, *cyl.control_points.shape))
    stack[:, 0] = stack[:, 0, :1]
    buffer = scene_tess.batch_buffer(200)  # one vertex buffer reused every frame, as a renderer does
    t_scene = median_time(lambda: scene_tess.full_positions(stack, out=buffer), repeat=9)
    print(f"scene of 200 solids at 32x32 per face ({200 * scene_tess.params.shape[0]} vertices): "
          f"{t_scene * 1e3:.2f} ms per frame = {1 / t_scene:.0f} frames per second")
    goals.check("200-solid scene frame rate", 1 / t_scene, 60.0, unit=" fps")
    return goals.finish()


if __name__ == "__main__":
    sys.exit(main())
