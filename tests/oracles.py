"""Independent oracles for the engine tests.

Nothing here calls the engine's evaluation code: the naive Cox-de Boor recursion
follows the textbook definition, and the scipy conversion rebuilds the
unrolled periodic knot vector from the documented convention itself.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import NdBSpline


def cox_de_boor(t, p, i, x):
    """B_{i,p}(x) on knots t by the recursive definition (0/0 := 0), right-continuous, closed at the end."""
    t = np.asarray(t, dtype=float)
    if p == 0:
        last = t[-1]
        inside = (t[i] <= x < t[i + 1]) or (x == last and t[i] < t[i + 1] == last)
        return 1.0 if inside else 0.0
    out = 0.0
    d1 = t[i + p] - t[i]
    if d1 > 0:
        out += (x - t[i]) / d1 * cox_de_boor(t, p - 1, i, x)
    d2 = t[i + p + 1] - t[i + 1]
    if d2 > 0:
        out += (t[i + p + 1] - x) / d2 * cox_de_boor(t, p - 1, i + 1, x)
    return out


def periodic_unrolled(knots, p):
    """Documented convention: one period t_0..t_n continued by t_{i+n} = t_i + T; returns (ext, fmap, n).

    ext has knots t_{-p} .. t_{n+p}; extended function m starts at t_{m-p} and is periodic function (m - p) mod n.
    """
    t = np.asarray(knots, dtype=float)
    n = t.size - 1
    period = t[-1] - t[0]
    idx = np.arange(-p, n + p + 1)
    ext = t[idx % n] + period * (idx // n)
    fmap = (np.arange(n + p) - p) % n
    return ext, fmap, n


def normalise(ext, a, b):
    return (np.asarray(ext, dtype=float) - a) / (b - a)


def naive_basis_row(knots, p, periodic, x):
    """All n basis functions at normalised x (a float), straight from the definition."""
    t = np.asarray(knots, dtype=float)
    if periodic:
        ext, fmap, n = periodic_unrolled(t, p)
        ext = normalise(ext, t[0], t[-1])
        xw = x - np.floor(x)
        row = np.zeros(n)
        for m in range(n + p):
            row[fmap[m]] += cox_de_boor(ext, p, m, xw)
        return row
    n = t.size - p - 1
    tn = normalise(t, t[p], t[n])
    if x >= 1.0:
        # closed at the right end of the domain: evaluate as the limit from the left
        x = np.nextafter(1.0, 0.0)
    return np.array([cox_de_boor(tn, p, i, x) for i in range(n)])


def to_scipy(solid):
    """The solid as a scipy NdBSpline on normalised, unrolled knots (periodic v wrapped by hand)."""
    ts, maps = [], []
    for b in solid.bases:
        t = np.asarray(b.knots, dtype=float)
        p = b.degree
        if b.periodic:
            ext, fmap, n = periodic_unrolled(t, p)
            ts.append(normalise(ext, t[0], t[-1]))
            maps.append(fmap)
        else:
            n = t.size - p - 1
            ts.append(normalise(t, t[p], t[n]))
            maps.append(np.arange(n))
    c = solid.control_points[np.ix_(*maps)]
    return NdBSpline(tuple(ts), c, tuple(b.degree for b in solid.bases))


def random_solid(rng, shape=(5, 6, 7), degree=(3, 2, 3), periodic=(False, False, False), clamped=True,
                 uniform=False):
    """A solid with random non-uniform knots and random control points near a box."""
    import myosolid as ms

    knots = []
    for n, p, per in zip(shape, degree, periodic, strict=True):
        if per:
            inner = np.sort(rng.random(n - 1)) if not uniform else np.linspace(0, 1, n + 1)[1:-1]
            knots.append(np.concatenate([[0.0], inner, [1.0]]) * 3.0 - 1.0)
        else:
            m = n - p + 1
            inner = np.sort(rng.random(m - 2)) if not uniform else np.linspace(0, 1, m)[1:-1]
            core = np.concatenate([[0.0], inner, [1.0]])
            if clamped:
                knots.append(np.concatenate([[0.0] * p, core, [1.0] * p]) * 2.0 + 0.5)
            else:
                lo = -np.sort(rng.random(p))[::-1] * 0.5
                hi = 1.0 + np.sort(rng.random(p)) * 0.5
                knots.append(np.concatenate([lo, core, hi]))
    g = np.meshgrid(*[np.linspace(0, 1, n) for n in shape], indexing="ij")
    cp = np.stack(g, -1) * [10.0, 12.0, 14.0] + rng.normal(scale=0.3, size=(*shape, 3))
    return ms.BSplineSolid(degree, knots, cp, periodic, topology="box" if not any(periodic) else "tube")


def random_muscle(rng):
    """A random valid muscle document: boxes, cylinders and tubes with samples and reports."""
    import myosolid as ms

    solids = {}
    for n in range(int(rng.integers(1, 3))):
        kind = rng.integers(3)
        degree = tuple(int(d) for d in rng.integers(1, 4, size=3))
        shape = tuple(int(d + 1 + rng.integers(0, 3)) for d in degree)
        if kind == 0:
            s = ms.box(rng.uniform(1, 50, 3), shape=shape, degree=degree)
        elif kind == 1:
            s = ms.cylinder(float(rng.uniform(1, 30)), float(rng.uniform(10, 300)), shape=(shape[0], shape[1] + 2,
                                                                                        shape[2]), degree=degree)
        else:
            s = ms.tube(1.0, 2.0, 5.0, shape=(shape[0], shape[1] + 2, shape[2]), degree=degree)
        cp = s.control_points + rng.normal(scale=1e-3, size=s.control_points.shape) * rng.random()
        if s.topology == "cylinder":
            cp[0] = cp[0, :1]
        s = s.with_control_points(cp * rng.uniform(0.5, 3.0))
        params = rng.random((s.n_control_points, 3))
        solids[f"s{n}"] = ms.SolidRecord(f"s{n}", s, fibre_group=str(rng.choice(["whole", "anterior"])),
                                         sample_parameters=params, sample_points=s.evaluate(params),
                                         fit_report={"residual_mm": float(rng.random()), "note": "x\u00e9"})
    return ms.Muscle(solids=solids, muscle={"name": "random", "side": "left"},
                     frame={"description": "random test frame"},
                     provenance={"method": "synthetic", "license": "CC0-1.0"})


def basis_maximum(knots, p, periodic, j):
    """Where basis function j (of the basis with these knots, degree and periodicity) is largest, and its value.

    scipy's ``BSpline.basis_element`` on the normalised knots of the function's support (unrolled by the
    documented convention for a periodic basis), sampled densely, then refined by bounded Brent search around
    the best sample. Returns ``(x, value, f)``: the parameter, normalised and wrapped into [0, 1) for a periodic
    basis, the maximum, and the function itself (of a normalised parameter).
    """
    from scipy.interpolate import BSpline
    from scipy.optimize import minimize_scalar

    t = np.asarray(knots, dtype=float)
    if periodic:
        ext, _, n = periodic_unrolled(t, p)
        local = normalise(ext, t[0], t[-1])[j + p:j + 2 * p + 2]     # extended function j + p is function j
    else:
        n = t.size - p - 1
        local = normalise(t, t[p], t[n])[j:j + p + 2]
    element = BSpline.basis_element(local, extrapolate=False)
    end = np.nextafter(local[-1], -np.inf)

    def f(y):   # closed at the end of the support (the left limit: 1 at a clamped end); periodic: period 1
        if periodic:
            y = local[0] + np.mod(np.asarray(y, dtype=float) - local[0], 1.0)
        return np.nan_to_num(element(np.minimum(y, end)))
    grid = np.linspace(local[0], local[-1], 4001)
    vals = f(grid)
    i = int(np.argmax(vals))
    best, fbest = float(grid[i]), float(vals[i])
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if hi > lo:
        res = minimize_scalar(lambda y: -float(f(y)), bounds=(lo, hi), method="bounded", options={"xatol": 1e-13})
        if -res.fun > fbest:
            best, fbest = float(res.x), -float(res.fun)
    if periodic:
        best -= np.floor(best)
    return best, fbest, f


def oracle_signed_volume(solid, points_per_span=8):
    """The integral of det J over [0, 1]^3: det J from the scipy conversion's derivatives, integrated with
    numpy's Gauss-Legendre rule on every span between the distinct normalised knots (8 points integrate
    det J exactly up to degree 5: it has degree 3p - 1 per direction)."""
    spl = to_scipy(solid)
    g, gw = np.polynomial.legendre.leggauss(points_per_span)
    xs, ws = [], []
    for t in spl.t:
        br = np.unique(t[(t >= 0.0) & (t <= 1.0)])
        h = (br[1:] - br[:-1])[:, None]
        xs.append((br[:-1, None] + 0.5 * h * (g + 1.0)).ravel())
        ws.append((0.5 * h * gw).ravel())
    pts = np.stack(np.meshgrid(*xs, indexing="ij"), -1).reshape(-1, 3)
    J = np.stack([spl(pts, nu=nu) for nu in ((1, 0, 0), (0, 1, 0), (0, 0, 1))], axis=-1)
    det = np.linalg.det(J).reshape(*(x.size for x in xs))
    return float(np.einsum("abc,a,b,c->", det, *ws))
