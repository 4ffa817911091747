"""Synthetic tractography with exact answers (test data: nothing here is measured).

A pennate muscle with a known fibre field inside a known surface:

* the surface: a spindle along z (length ``L``), elliptic sections with semi-axes
  ``a p(z)`` and ``b p(z)``, ``p(z) = 0.45 + 0.55 sin(pi z / L)``, closed by flat
  end caps; its inside test is analytic;
* the fibres: ``d(x) = normalise((0.1 x / a, sin theta, cos theta))`` with
  ``theta = theta0 + 6 deg * y / b``: unipennate (fibres climb from the deep face
  y < 0 to the superficial face y > 0), curving with depth and fanning across;
* true fascicles: the field's streamlines (RK4, 0.25 mm) from surface to surface
  through random seeds; their lengths are the exact fascicle lengths;
* tractography: each true fascicle sampled every ``step`` mm with Gaussian noise,
  a share cut short at one or both ends (tracking stops early), and spurious
  tracts (random walks turning 50 degrees a step) added.

Also :func:`bipennate_field` for the real soleus mesh: fibres converging on a
central plane from both sides at ``theta`` to the muscle's long axis (two groups).
"""

from __future__ import annotations

import numpy as np
import trimesh

L, A, B = 160.0, 22.0, 11.0
THETA0 = np.radians(22.0)


def profile(z):
    return 0.45 + 0.55 * np.sin(np.pi * np.clip(z, 0.0, L) / L)


def spindle_mesh(n_z: int = 81, n_t: int = 96) -> trimesh.Trimesh:
    """The closed spindle surface (mm), outward normals."""
    z = np.linspace(0.0, L, n_z)
    t = np.linspace(0.0, 2 * np.pi, n_t, endpoint=False)
    zz, tt = np.meshgrid(z, t, indexing="ij")
    pr = profile(zz)
    v = np.stack([A * pr * np.cos(tt), B * pr * np.sin(tt), zz], -1).reshape(-1, 3)
    faces = []
    for i in range(n_z - 1):
        for j in range(n_t):
            a, b = i * n_t + j, i * n_t + (j + 1) % n_t
            c, d = a + n_t, b + n_t
            faces += [[a, b, d], [a, d, c]]
    c0 = len(v)
    c1 = c0 + 1
    v = np.vstack([v, [[0, 0, 0], [0, 0, L]]])
    for j in range(n_t):
        faces.append([c0, (j + 1) % n_t, j])
        k = (n_z - 1) * n_t
        faces.append([c1, k + j, k + (j + 1) % n_t])
    m = trimesh.Trimesh(v, np.array(faces), process=False)
    assert m.is_watertight and m.volume > 0
    return m


def inside(p) -> np.ndarray:
    """Analytic inside test of the spindle (the polygonal mesh differs from it by < 0.1 mm)."""
    p = np.atleast_2d(p)
    pr = profile(p[:, 2])
    return ((p[:, 0] / (A * pr)) ** 2 + (p[:, 1] / (B * pr)) ** 2 <= 1.0) & (p[:, 2] >= 0) & (p[:, 2] <= L)


def field(p) -> np.ndarray:
    """The true unit fibre direction at points (origin to insertion: +z)."""
    p = np.atleast_2d(p)
    th = THETA0 + np.radians(6.0) * p[:, 1] / B
    d = np.column_stack([0.1 * p[:, 0] / A, np.sin(th), np.cos(th)])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _trace(seed, sign, h=0.25, limit=400.0):
    pts = [np.asarray(seed, dtype=float)]
    s = 0.0
    while s < limit:
        x = pts[-1]
        k1 = field(x)[0]
        k2 = field(x + 0.5 * h * sign * k1)[0]
        k3 = field(x + 0.5 * h * sign * k2)[0]
        k4 = field(x + h * sign * k3)[0]
        y = x + h * sign * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        if not inside(y)[0]:
            a, b = x, y
            for _ in range(40):
                m = 0.5 * (a + b)
                if inside(m)[0]:
                    a = m
                else:
                    b = m
            pts.append(0.5 * (a + b))
            break
        pts.append(y)
        s += h
    return np.array(pts)


def true_fascicles(n: int, seed: int = 0) -> list:
    """``n`` exact fascicles (origin end first), through seeds uniform in the volume."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        p = rng.uniform([-A, -B, 0], [A, B, L], (4 * n, 3))
        for q in p[inside(p)]:
            back = _trace(q, -1.0)[::-1]
            fwd = _trace(q, 1.0)
            out.append(np.vstack([back[:-1], fwd]))
            if len(out) == n:
                break
    return out


def resample(x, step):
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
    t = np.arange(0.0, s[-1], step)
    if s[-1] - t[-1] > 1e-9:
        t = np.append(t, s[-1])
    return np.column_stack([np.interp(t, s, x[:, d]) for d in range(3)])


def tractography(n: int = 300, *, seed: int = 0, noise: float = 0.3, step: float = 1.0, cut_share: float = 0.6,
                 spurious: float = 0.06):
    """Noisy, partly truncated tracts with spurious ones; returns (tracts, truth) where ``truth`` holds the exact
    fascicle of each real tract (None for spurious), the cut at each end (mm) and a shuffled order."""
    rng = np.random.default_rng(seed + 1)

    def start(r):
        return np.array([r.uniform(-A / 2, A / 2), r.uniform(-B / 2, B / 2), r.uniform(20, L - 20)])
    return _observe(true_fascicles(n, seed), rng, start, int(spurious * n), noise=noise, step=step,
                    cut_share=cut_share)


def _observe(fascicles, rng, start, n_spurious: int, *, noise: float, step: float, cut_share: float):
    """What tracking makes of exact fascicles: sampled every ``step`` mm, a share cut short at one or both ends,
    half reversed (tracking has no sense), with Gaussian noise; and ``n_spurious`` random walks from ``start(rng)``
    turning 50 degrees a step. Returns (tracts, info) shuffled; info holds each real tract's fascicle and cuts."""
    tracts, info = [], []
    for f in fascicles:
        r = resample(f, step)
        cut = [0, 0]
        if rng.random() < cut_share:
            for e in (0, 1):
                if rng.random() < 0.6:
                    cut[e] = int(rng.integers(1, max(2, len(r) // 5)))
        r = r[cut[0]:len(r) - cut[1]]
        if len(r) < 3:
            continue
        if rng.random() < 0.5:
            r = r[::-1]
        tracts.append(r + rng.normal(0.0, noise, r.shape))
        info.append({"fascicle": f, "cut_points": cut})
    for _ in range(n_spurious):
        q = start(rng)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        pts = [q]
        for _ in range(int(rng.integers(15, 60))):
            d = d + np.tan(np.radians(50)) * rng.normal(size=3) / np.sqrt(3)
            d /= np.linalg.norm(d)
            pts.append(pts[-1] + step * d)
        tracts.append(np.array(pts))
        info.append(None)
    order = rng.permutation(len(tracts))
    return [tracts[i] for i in order], [info[i] for i in order]


def write_csv(path, tracts, groups=None):
    lines = ["tract,group,index,x,y,z"]
    for i, t in enumerate(tracts):
        g = groups[i] if groups else "belly"
        lines += [f"t{i},{g},{k},{x:.6f},{y:.6f},{z:.6f}" for k, (x, y, z) in enumerate(t)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_trk(path, tracts, *, affine=None):
    import nibabel as nib
    from nibabel.streamlines import Tractogram

    aff = np.eye(4) if affine is None else affine
    tg = Tractogram([np.asarray(t, dtype=np.float32) for t in tracts], affine_to_rasmm=np.eye(4))
    hdr = {"voxel_sizes": (1.0, 1.0, 1.0), "dimensions": (256, 256, 256), "voxel_to_rasmm": aff}
    nib.streamlines.save(tg, str(path), header=hdr)
    return path


def write_tck(path, tracts):
    import nibabel as nib
    from nibabel.streamlines import Tractogram

    tg = Tractogram([np.asarray(t, dtype=np.float32) for t in tracts], affine_to_rasmm=np.eye(4))
    nib.streamlines.save(tg, str(path))
    return path


def write_vtk(path, tracts):
    """Legacy ASCII VTK polylines, written by hand (the format's own LINES record)."""
    pts = np.concatenate(tracts)
    out = ["# vtk DataFile Version 3.0", "synthetic tracts", "ASCII", "DATASET POLYDATA",
           f"POINTS {len(pts)} double"]
    out += [f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in pts]
    out.append(f"LINES {len(tracts)} {len(tracts) + len(pts)}")
    k = 0
    for t in tracts:
        out.append(" ".join(map(str, [len(t), *range(k, k + len(t))])))
        k += len(t)
    path.write_text("\n".join(out) + "\n", encoding="ascii")
    return path


def write_vtk_binary(path, tracts):
    """Legacy BINARY VTK polylines (big-endian, as the format requires)."""
    pts = np.concatenate(tracts).astype(">f4")
    conn = []
    for k, t in enumerate(tracts):
        start = sum(len(x) for x in tracts[:k])
        conn += [len(t), *range(start, start + len(t))]
    body = (b"# vtk DataFile Version 3.0\nsynthetic tracts\nBINARY\nDATASET POLYDATA\n"
            + f"POINTS {len(pts)} float\n".encode() + pts.tobytes() + b"\n"
            + f"LINES {len(tracts)} {len(conn)}\n".encode() + np.asarray(conn, dtype=">i4").tobytes() + b"\n")
    path.write_bytes(body)
    return path


def write_vtp(path, tracts, *, binary=False):
    """VTK XML PolyData with Points and Lines (ascii, or base64 with a UInt32 size header)."""
    import base64

    pts = np.concatenate(tracts)
    conn = np.arange(len(pts))
    off = np.cumsum([len(t) for t in tracts])

    def arr(name, a, kind, comps=1):
        if binary:
            raw = np.asarray(a, dtype={"Float64": "<f8", "Int64": "<i8"}[kind]).tobytes()
            text = base64.b64encode(np.uint32(len(raw)).tobytes() + raw).decode()
            fmt = "binary"
        else:
            text, fmt = " ".join(map(repr, np.asarray(a).ravel().tolist())), "ascii"
        return (f'<DataArray type="{kind}" Name="{name}" NumberOfComponents="{comps}" format="{fmt}">'
                f"{text}</DataArray>")

    xml = ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
           'header_type="UInt32"><PolyData>'
           f'<Piece NumberOfPoints="{len(pts)}" NumberOfLines="{len(tracts)}">'
           f"<Points>{arr('Points', pts, 'Float64', 3)}</Points>"
           f"<Lines>{arr('connectivity', conn, 'Int64')}{arr('offsets', off, 'Int64')}</Lines>"
           "</Piece></PolyData></VTKFile>\n")
    path.write_text(xml, encoding="ascii")
    return path


def unipennate_in_mesh(mesh, *, theta_deg: float = 25.0, spread_deg: float = 5.0):
    """A known unipennate field inside any muscle mesh: about the mesh's long axis ``L`` (first principal
    axis, low to high), fibres tilted by ``theta`` towards its thinnest axis ``n``, varying by
    ``spread`` across the middle axis. Returns ``field(points) -> unit directions``."""
    v = np.asarray(mesh.vertices, dtype=float)
    c = v.mean(axis=0)
    _, s, vt = np.linalg.svd(v - c, full_matrices=False)
    long_, mid, thin = vt
    if long_[np.argmax(np.abs(long_))] < 0:
        long_ = -long_
    extent = np.abs((v - c) @ mid).max()

    def field(p):
        p = np.atleast_2d(p)
        th = np.radians(theta_deg + spread_deg * ((p - c) @ mid) / extent)
        d = np.cos(th)[:, None] * long_ + np.sin(th)[:, None] * thin
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    return field


def tracts_in_mesh(mesh, field, n: int = 300, *, seed: int = 0, noise: float = 0.3, step: float = 1.0,
                   cut_share: float = 0.6, spurious: float = 0.06, h: float = 0.5):
    """Tractography of a known field in a mesh: streamlines (RK4, ``h`` mm) from random inside seeds to the
    surface both ways, sampled every ``step`` mm with noise, cut short and with spurious tracts, as
    :func:`tractography`. Returns (tracts, info) with each real tract's exact fascicle."""
    from myosolid._tracts import SurfaceTest

    surf = SurfaceTest(mesh)
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    seeds = []
    while len(seeds) < n:
        p = rng.uniform(lo, hi, (4 * n, 3))
        seeds += list(p[surf.inside(p)])
    seeds = np.array(seeds[:n])

    def trace(sign):
        pts = [seeds.copy()]
        alive = np.ones(n, dtype=bool)
        for _ in range(int(2 * np.linalg.norm(hi - lo) / h)):
            x = pts[-1]
            k1 = field(x)
            k2 = field(x + 0.5 * h * sign * k1)
            k3 = field(x + 0.5 * h * sign * k2)
            k4 = field(x + h * sign * k3)
            y = x + h * sign * (k1 + 2 * k2 + 2 * k3 + k4) / 6
            out = alive & ~surf.inside(y)
            if out.any():
                y[out] = surf.crossing(x[out], y[out])
            y[~alive] = x[~alive]
            alive &= ~out
            pts.append(y)
            if not alive.any():
                break
        return np.stack(pts, axis=1)          # (n, steps, 3), frozen after the exit

    fwd, back = trace(1.0), trace(-1.0)
    fascicles = []
    for i in range(n):
        f = np.vstack([back[i, ::-1][:-1], fwd[i]])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(f, axis=0), axis=1) > 1e-9])
        fascicles.append(f[keep])
    return _observe(fascicles, np.random.default_rng(seed + 1), lambda r: seeds[int(r.integers(n))],
                    int(spurious * n), noise=noise, step=step, cut_share=cut_share)


def write_mat(path, tracts):
    """MATLAB .mat as the MuscleDTI-style pipelines write it: tracts_xyz (3 x N) and fibindex (n x 2, 1-based)."""
    import scipy.io

    xyz = np.concatenate(tracts).T
    ends = np.cumsum([len(t) for t in tracts])
    fibindex = np.column_stack([ends - [len(t) for t in tracts] + 1, ends])
    scipy.io.savemat(str(path), {"tracts_xyz": xyz, "fibindex": fibindex.astype(float)})
    return path
