"""Fibre tracts from measured data: diffusion-MRI tractography and digitised fibre bundles.

:func:`read_tracts` reads polylines (mm) from TrackVis ``.trk`` and MRtrix ``.tck``
(through nibabel's streamlines API, in RAS+ millimetres through the header's
affine), VTK polylines (legacy ``.vtk`` POLYDATA, ASCII or binary, and XML ``.vtp``,
read here: meshio reads neither) and CSV
(``tract,x,y,z`` and optional ``group`` and ``index``, mm) and MATLAB ``.mat`` of
the MuscleDTI-style pipelines (``tracts_xyz`` and ``fibindex``, mm). Digitised
bundles (``bundle,group,index,x,y,z``) read the same way.

:func:`clean_tracts` does what users of muscle tractography expect before a
tract is trusted (after Bolsterlee et al. 2015-2019 and the MuscleDTI toolbox):

1. keep the longest run of each tract inside the muscle surface, cut where it
   crosses the surface (bisection on the segment); a tract with a second inside
   run of at least ``reenter_mm`` is dropped (``leaves_and_reenters``);
2. drop tracts shorter than ``min_length_mm`` (``too_short``) and tracts that turn
   by more than ``max_turn_deg`` between successive ``turn_window_mm`` chords
   (``too_curved``);
3. orient each from origin to insertion (its chord along the line of action);
4. extrapolate each end along its end tangent (a line fitted to the last
   ``fit_window_mm``) to the surface, at most ``max_extension`` of its length;
   a tract that cannot reach the surface at both ends is dropped
   (``short_of_surface``);
5. drop tracts whose chord deviates by more than ``max_deviation_deg`` from the
   median chord of their ``neighbours`` nearest tracts (by mid point):
   ``direction_outlier``.

Every decision is counted in :attr:`CleanedTracts.report`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ._errors import ParameterError, ReconstructionError
from ._kernels import ray_parity
from ._typing import FloatArray

__all__ = ["Tracts", "read_tracts", "CleanedTracts", "clean_tracts", "SurfaceTest", "TRACT_SUFFIXES",
           "polyline_lengths", "resample_polyline", "TRACT_LIMITS"]

TRACT_SUFFIXES = (".trk", ".tck", ".vtk", ".vtp", ".csv", ".mat")
# read limits, checked before the points are read
TRACT_LIMITS = {"max_bytes": 512 * 2 ** 20, "max_tracts": 200_000, "max_points": 20_000_000}
# the median step of tractography is 0.2-2 mm; outside [0.01, 20] mm the units are not millimetres
STEP_RANGE_MM = (0.01, 20.0)


@dataclass
class Tracts:
    """Polylines in mm, one per tract, with a group name each and where they came from.

    Attributes
    ----------
    polylines : list of ndarray, shape (n_i, 3)
    groups : list of str
        The fibre group of each (CSV ``group``, a ``.trk`` per-streamline ``group`` as ``group<N>``; else
        ``"whole"``, the muscle as one group).
    source : dict
        ``path``, ``format``, ``frame`` (in words) and ``units`` ("mm").
    ids : list of str
        The tract's name in its file (CSV ``tract`` column, else its index).
    """

    polylines: list
    groups: list
    source: dict = field(default_factory=dict)
    ids: list = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.ids:
            self.ids = [str(i) for i in range(len(self.polylines))]

    def __len__(self) -> int:
        return len(self.polylines)

    def points(self) -> FloatArray:
        """Every vertex, shape (sum n_i, 3)."""
        return np.concatenate(self.polylines) if self.polylines else np.empty((0, 3))


def _error(path, msg: str, *, code: str = "TRACTS_INVALID") -> ReconstructionError:
    return ReconstructionError(f"{path}: {msg}", code=code)


def _read_nibabel(path: Path, fmt: str):
    import nibabel as nib
    try:
        obj = nib.streamlines.load(str(path), lazy_load=True)
    except Exception as exc:  # nibabel raises many kinds on a damaged header  # noqa: BLE001
        raise _error(path, f"not a readable {fmt} file ({type(exc).__name__}: {exc})") from None
    hdr = obj.header
    count = hdr.get("nb_streamlines", hdr.get("count"))
    try:
        count = int(count)
    except (TypeError, ValueError):
        count = None
    if count is not None and count > TRACT_LIMITS["max_tracts"]:
        raise _error(path, f"header says {count} streamlines; the limit is {TRACT_LIMITS['max_tracts']}",
                     code="TRACTS_TOO_LARGE")
    lines, groups, total = [], [], 0
    try:
        # the header was read lazily for the limits; the points are read eagerly, since nibabel's lazy TrackVis
        # streamlines skip the half-voxel shift of the voxel-to-RAS convention (0.5 voxel off)
        obj = nib.streamlines.load(str(path), lazy_load=False)
        for i, item in enumerate(obj.tractogram):
            pts = np.asarray(item.streamline, dtype=np.float64)
            total += len(pts)
            if i >= TRACT_LIMITS["max_tracts"] or total > TRACT_LIMITS["max_points"]:
                raise _error(path, f"more than {TRACT_LIMITS['max_tracts']} streamlines or "
                                   f"{TRACT_LIMITS['max_points']} points", code="TRACTS_TOO_LARGE")
            lines.append(pts)
            g = item.data_for_streamline.get("group") if item.data_for_streamline else None
            groups.append("whole" if g is None else f"group{int(np.asarray(g).ravel()[0])}")
    except ReconstructionError:
        raise
    except Exception as exc:  # noqa: BLE001  (a truncated body surfaces while iterating)
        raise _error(path, f"streamline {len(lines)}: cannot be read ({type(exc).__name__}: {exc})") from None
    frame = "RAS+ mm (world coordinates through the header's voxel-to-RAS affine)"
    return lines, groups, frame, None


_VTK_TYPES = {"float": ">f4", "double": ">f8", "int": ">i4", "unsigned_int": ">u4", "long": ">i8",
              "unsigned_long": ">u8", "vtktypeint64": ">i8", "vtkidtype": ">i8", "short": ">i2", "char": "i1",
              "unsigned_char": "u1"}


def _read_legacy_vtk(path: Path, data: bytes):
    """Legacy VTK POLYDATA: POINTS and LINES (ASCII or BINARY, big-endian as the format says); the version 5
    OFFSETS/CONNECTIVITY form too."""
    head = data[:256].split(b"\n")
    if len(head) < 4 or not head[0].startswith(b"# vtk DataFile"):
        raise _error(path, "not a legacy VTK file (no '# vtk DataFile' header)")
    binary = head[2].strip().upper() == b"BINARY"
    pos = sum(len(x) + 1 for x in head[:3])

    def line():
        nonlocal pos
        while True:
            end = data.find(b"\n", pos)
            if end < 0:
                raise _error(path, "ends before its POINTS and LINES")
            text = data[pos:end].strip()
            pos = end + 1
            if text:
                return text.decode("ascii", "replace").split()

    def values(n, kind):
        nonlocal pos
        if n < 0 or n > 3 * TRACT_LIMITS["max_points"]:
            raise _error(path, f"{n} values: beyond the read limits", code="TRACTS_TOO_LARGE")
        if binary:
            dt = np.dtype(_VTK_TYPES.get(kind.lower(), ">f4"))
            out = np.frombuffer(data, dtype=dt, count=n, offset=pos)
            pos += n * dt.itemsize
            return out.astype(np.float64 if dt.kind == "f" else np.int64)
        words: list = []
        while len(words) < n:
            words += line()
        return np.asarray(words[:n], dtype=np.float64 if kind in ("float", "double") else np.int64)

    points = None
    lines = []
    try:
        while pos < len(data):
            try:
                words = line()
            except ReconstructionError:
                break
            key = words[0].upper()
            if key == "DATASET" and words[1].upper() != "POLYDATA":
                raise _error(path, f"a VTK {words[1]} dataset; tracts are POLYDATA with LINES (polylines)")
            if key == "POINTS":
                points = values(3 * int(words[1]), words[2]).reshape(-1, 3)
            elif key == "LINES":
                n, size = int(words[1]), int(words[2])
                if data[pos:pos + 64].lstrip().upper().startswith(b"OFFSETS"):   # the version 5 form
                    w = line()
                    off = values(n, w[1])
                    w = line()
                    conn = values(size, w[1])
                    lines = [conn[off[k]:off[k + 1]] for k in range(n - 1)]
                else:
                    flat = values(size, "int")
                    k = 0
                    while k < len(flat):
                        m = int(flat[k])
                        lines.append(flat[k + 1:k + 1 + m])
                        k += m + 1
                break
    except ReconstructionError:
        raise
    except (ValueError, IndexError) as exc:
        raise _error(path, f"damaged VTK record ({exc})") from None
    if points is None:
        raise _error(path, "no POINTS record")
    try:
        return [points[np.asarray(c, dtype=np.int64)] for c in lines]
    except IndexError:
        raise _error(path, "a LINES record names a point that does not exist") from None


def _read_vtp(path: Path, data: bytes):
    """VTK XML PolyData (.vtp): Points and Lines (connectivity, offsets) as ascii or base64 binary DataArrays,
    optionally zlib-compressed."""
    import base64
    import xml.etree.ElementTree as ET
    import zlib

    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise _error(path, f"not VTK XML ({exc})") from None
    if root.get("type") != "PolyData":
        raise _error(path, f"a VTK {root.get('type')!r} file; tracts are PolyData with Lines")
    head = np.dtype("<u8" if root.get("header_type") == "UInt64" else "<u4")
    order = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
    zipped = root.get("compressor") is not None
    types = {"Float32": "f4", "Float64": "f8", "Int32": "i4", "Int64": "i8", "UInt32": "u4", "UInt64": "u8"}

    def array(el):
        dt = np.dtype(order + types.get(el.get("type"), "f4"))
        text = (el.text or "").strip()
        if el.get("format") == "ascii":
            return np.asarray(text.split(), dtype=dt)
        raw = base64.b64decode(text)
        if not zipped:
            n = int(np.frombuffer(raw[:head.itemsize], head)[0])
            return np.frombuffer(raw[head.itemsize:head.itemsize + n], dt)
        nb = int(np.frombuffer(raw[:head.itemsize], head)[0])
        hdr_len = head.itemsize * (3 + nb)
        sizes = np.frombuffer(raw[:hdr_len], head)[3:]
        # the header is itself base64 of its own length; the blocks follow
        hdr_b64 = int(np.ceil(hdr_len / 3) * 4)
        body = base64.b64decode(text[hdr_b64:])
        # the header gives the uncompressed size: refused beyond the limits before anything is inflated, and no
        # block may inflate past its stated size (a small file cannot unpack into unbounded memory)
        block = int(np.frombuffer(raw[head.itemsize:2 * head.itemsize], head)[0])
        if nb * block > 3 * 8 * TRACT_LIMITS["max_points"]:
            raise _error(path, f"a DataArray of {nb * block} bytes uncompressed; beyond the read limits",
                         code="TRACTS_TOO_LARGE")
        out, k = [], 0
        for sz in sizes:
            inflater = zlib.decompressobj()
            part = inflater.decompress(body[k:k + int(sz)], block)
            if inflater.unconsumed_tail:
                raise _error(path, "a compressed block inflates beyond its stated size")
            out.append(part)
            k += int(sz)
        return np.frombuffer(b"".join(out), dt)

    piece = root.find("./PolyData/Piece")
    if piece is None:
        raise _error(path, "no PolyData Piece")
    pts_el = piece.find("./Points/DataArray")
    conn_el = piece.find("./Lines/DataArray[@Name='connectivity']")
    off_el = piece.find("./Lines/DataArray[@Name='offsets']")
    if pts_el is None or conn_el is None or off_el is None:
        raise _error(path, "need Points and Lines (connectivity, offsets)")
    try:
        pts = array(pts_el).astype(np.float64).reshape(-1, 3)
        conn = array(conn_el).astype(np.int64)
        off = np.concatenate([[0], array(off_el).astype(np.int64)])
        return [pts[conn[off[k]:off[k + 1]]] for k in range(len(off) - 1)]
    except ReconstructionError:
        raise
    except (ValueError, IndexError, zlib.error) as exc:
        raise _error(path, f"damaged DataArray ({exc})") from None


def _read_vtk(path: Path):
    data = path.read_bytes()
    lines = _read_vtp(path, data) if path.suffix.lower() == ".vtp" else _read_legacy_vtk(path, data)
    if len(lines) > TRACT_LIMITS["max_tracts"]:
        raise _error(path, f"more than {TRACT_LIMITS['max_tracts']} tracts", code="TRACTS_TOO_LARGE")
    return lines, ["whole"] * len(lines), "as written in the file (mm)", None


def _read_mat(path: Path):
    """MATLAB ``.mat`` of the MuscleDTI-style pipelines: ``tracts_xyz`` (3 x N points, or N x 3) and ``fibindex``
    (n x 2: first and last column of each tract, 1-based)."""
    import scipy.io

    try:
        # the variables' shapes from their headers first: a compressed file could inflate without bound
        shapes = {name: shape for name, shape, _ in scipy.io.whosmat(str(path))}
        for name in ("tracts_xyz", "fibindex"):
            if int(np.prod(shapes.get(name, (0,)), dtype=np.float64)) > 3 * TRACT_LIMITS["max_points"]:
                raise _error(path, f"{name} has shape {shapes[name]}; beyond the read limits",
                             code="TRACTS_TOO_LARGE")
        data = scipy.io.loadmat(str(path), variable_names=["tracts_xyz", "fibindex"])
    except ReconstructionError:
        raise
    except Exception as exc:  # noqa: BLE001  (scipy raises several kinds on a damaged or v7.3 file)
        raise _error(path, f"not a readable MATLAB file ({type(exc).__name__}: {exc}); MATLAB v7.3 (HDF5) files "
                           "need saving with -v7") from None
    if "tracts_xyz" not in data or "fibindex" not in data:
        raise _error(path, "need the variables tracts_xyz (3 x N points) and fibindex (n x 2, 1-based first and "
                           f"last point); found {', '.join(k for k in data if not k.startswith('__')) or 'none'}")
    xyz = np.asarray(data["tracts_xyz"], dtype=np.float64)
    idx = np.asarray(data["fibindex"])
    if xyz.ndim != 2 or 3 not in xyz.shape:
        raise _error(path, f"tracts_xyz: got shape {xyz.shape}; need 3 x N")
    if xyz.shape[0] == 3 and xyz.shape[1] != 3:
        xyz = xyz.T
    if idx.ndim != 2 or idx.shape[1] != 2:
        raise _error(path, f"fibindex: got shape {idx.shape}; need n x 2")
    if xyz.shape[0] > TRACT_LIMITS["max_points"]:
        raise _error(path, f"{xyz.shape[0]} points; the limit is {TRACT_LIMITS['max_points']}", code="TRACTS_TOO_LARGE")
    if len(idx) > TRACT_LIMITS["max_tracts"]:
        raise _error(path, f"{len(idx)} tracts; the limit is {TRACT_LIMITS['max_tracts']}", code="TRACTS_TOO_LARGE")
    if not np.all(np.isfinite(idx)) or np.any(idx != np.round(idx)):
        raise _error(path, "fibindex: need whole numbers")
    idx = idx.astype(np.int64)
    lines = []
    for row, (a, b) in enumerate(idx, start=1):
        if not 1 <= a <= b <= len(xyz):
            raise _error(path, f"fibindex row {row}: columns {a} to {b}; need 1 <= first <= last <= {len(xyz)}")
        lines.append(xyz[a - 1:b])
    return lines, ["whole"] * len(lines), "as written in the file (mm)", None


def _read_csv(path: Path, text: str):
    reader = csv.DictReader(text.splitlines())
    fields = set(reader.fieldnames or ())
    key = "tract" if "tract" in fields else "bundle" if "bundle" in fields else None
    if key is None or not {"x", "y", "z"} <= fields:
        raise _error(path, "need a CSV header with tract (or bundle), x, y, z and optionally group and index")
    rows: dict[str, list] = {}
    groups: dict[str, str] = {}
    for line, r in enumerate(reader, start=2):
        if line - 1 > TRACT_LIMITS["max_points"]:
            raise _error(path, f"more than {TRACT_LIMITS['max_points']} points", code="TRACTS_TOO_LARGE")
        name = r[key]
        try:
            idx = int(r["index"]) if r.get("index") not in (None, "") else len(rows.get(name, ()))
            xyz = (float(r["x"]), float(r["y"]), float(r["z"]))
        except (TypeError, ValueError):
            raise _error(path, f"line {line}: index and x, y, z must be numbers") from None
        if not all(math.isfinite(c) for c in xyz):
            raise _error(path, f"line {line}: coordinates must be finite", code="TRACTS_NOT_FINITE")
        g = (r.get("group") or "").strip() or "whole"
        if name in groups and groups[name] != g:
            raise _error(path, f"line {line}: tract {name!r} changes group ({groups[name]!r} to {g!r})")
        groups[name] = g
        rows.setdefault(name, []).append((idx, *xyz))
        if len(rows) > TRACT_LIMITS["max_tracts"]:
            raise _error(path, f"more than {TRACT_LIMITS['max_tracts']} tracts", code="TRACTS_TOO_LARGE")
    lines, gs, ids = [], [], []
    for name, pts in rows.items():
        pts.sort(key=lambda q: q[0])
        lines.append(np.array([q[1:] for q in pts], dtype=np.float64))
        gs.append(groups[name])
        ids.append(name)
    return lines, gs, "as written in the file (mm)", ids


def read_tracts(path, *, frame: str | None = None, check_units: bool = True) -> Tracts:
    """Read fibre tracts (polylines, mm) from ``.trk``, ``.tck``, ``.vtk``, ``.vtp``, ``.csv`` or ``.mat``.

    Parameters
    ----------
    path : path
    frame : str, optional
        The frame in words, when the file's own statement is not the whole story.
    check_units : bool
        Refuse a median step outside 0.01-20 mm (tractography steps 0.2-2 mm). Off for digitised bundles,
        whose few points per bundle lie far apart.

    Returns
    -------
    Tracts
        ``source["frame"]`` says which frame the points are in: RAS+ mm for
        ``.trk``/``.tck`` (nibabel applies the header's affine), the file's
        own coordinates for VTK and CSV.

    Raises
    ------
    ReconstructionError
        ``TRACTS_UNREADABLE`` (missing, a folder), ``TRACTS_FORMAT`` (unknown
        suffix), ``TRACTS_TOO_LARGE`` (beyond :data:`TRACT_LIMITS`, checked
        before the points are read), ``TRACTS_INVALID`` (with the line or the
        streamline), ``TRACTS_NOT_FINITE``, ``TRACTS_EMPTY`` and
        ``TRACTS_UNITS`` (a median step outside 0.01-20 mm: not millimetres).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in TRACT_SUFFIXES:
        raise _error(path, f"unknown tract format {suffix or '(no suffix)'!r}; need one of "
                           f"{', '.join(TRACT_SUFFIXES)}", code="TRACTS_FORMAT")
    try:
        size = p.stat().st_size
        if not p.is_file():
            raise IsADirectoryError(21, "not a file")
    except OSError as exc:
        raise _error(path, f"cannot read ({exc.strerror})", code="TRACTS_UNREADABLE") from None
    if size > TRACT_LIMITS["max_bytes"]:
        raise _error(path, f"{size} bytes; the limit is {TRACT_LIMITS['max_bytes']}", code="TRACTS_TOO_LARGE")
    ids = None
    if suffix in (".trk", ".tck"):
        lines, groups, said, ids = _read_nibabel(p, suffix)
    elif suffix in (".vtk", ".vtp"):
        lines, groups, said, ids = _read_vtk(p)
    elif suffix == ".mat":
        lines, groups, said, ids = _read_mat(p)
    else:
        try:
            text = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise _error(path, f"cannot read as UTF-8 text ({exc})", code="TRACTS_UNREADABLE") from None
        lines, groups, said, ids = _read_csv(p, text)
    keep = [i for i, x in enumerate(lines) if len(x) >= 2]
    if not keep:
        raise _error(path, "no tract with two or more points", code="TRACTS_EMPTY")
    for i in keep:
        if not np.all(np.isfinite(lines[i])):
            raise _error(path, f"tract {ids[i] if ids else i}: coordinates must be finite", code="TRACTS_NOT_FINITE")
    lines = [lines[i] for i in keep]
    groups = [groups[i] for i in keep]
    ids = [ids[i] for i in keep] if ids else [str(i) for i in keep]
    steps = np.concatenate([np.linalg.norm(np.diff(x, axis=0), axis=1) for x in lines])
    med = float(np.median(steps))
    if check_units and not STEP_RANGE_MM[0] <= med <= STEP_RANGE_MM[1]:
        raise _error(path, f"the median step between tract points is {med:.3g}, outside {STEP_RANGE_MM[0]:g}-"
                           f"{STEP_RANGE_MM[1]:g} mm (tractography steps 0.2-2 mm), so the points are not in "
                           "millimetres (convert them, e.g. metres x 1000)", code="TRACTS_UNITS")
    source = {"path": str(p), "format": suffix[1:], "frame": frame or said, "units": "mm",
              "median_step_mm": med}
    return Tracts(lines, groups, source, ids)


# ------------------------------------------------------------------ the muscle surface
class SurfaceTest:
    """Inside tests and surface crossings against a closed triangle mesh (mm).

    Inside is the parity of a +z ray's crossings (compiled, triangles binned on
    an (x, y) grid); a crossing of a segment is found by bisection to
    ``1e-6`` of its length; the surface normal at a point is that of the
    triangle with the nearest centroid.
    """

    def __init__(self, mesh) -> None:
        tris = np.ascontiguousarray(np.asarray(mesh.triangles, dtype=np.float64))
        if tris.ndim != 3 or len(tris) < 4:
            raise ParameterError("mesh: need a closed triangle mesh")
        self.tris = tris
        lo = tris.reshape(-1, 3).min(axis=0)
        hi = tris.reshape(-1, 3).max(axis=0)
        self.bounds = (lo, hi)
        ext = hi - lo
        self.size = float(max(ext[0], ext[1]) / max(8.0, math.sqrt(len(tris) / 2.0)))
        self.lo = lo[:2] - 1e-9 * self.size
        self.nx = int(ext[0] / self.size) + 2
        self.ny = int(ext[1] / self.size) + 2
        bx0 = ((tris[:, :, 0].min(axis=1) - self.lo[0]) / self.size).astype(np.int64)
        bx1 = ((tris[:, :, 0].max(axis=1) - self.lo[0]) / self.size).astype(np.int64)
        by0 = ((tris[:, :, 1].min(axis=1) - self.lo[1]) / self.size).astype(np.int64)
        by1 = ((tris[:, :, 1].max(axis=1) - self.lo[1]) / self.size).astype(np.int64)
        cells, owners = [], []
        for t in range(len(tris)):  # a few cells per triangle: built once per mesh
            ii, jj = np.meshgrid(np.arange(bx0[t], bx1[t] + 1), np.arange(by0[t], by1[t] + 1), indexing="ij")
            c = (ii * self.ny + jj).ravel()
            cells.append(c)
            owners.append(np.full(len(c), t))
        cell = np.concatenate(cells)
        owner = np.concatenate(owners)
        order = np.argsort(cell, kind="stable")
        self.members = owner[order].astype(np.int64)
        self.start = np.searchsorted(cell[order], np.arange(self.nx * self.ny + 1)).astype(np.int64)
        cen = tris.mean(axis=1)
        self._tree = cKDTree(cen)
        n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        self._normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.scale = float(np.linalg.norm(ext))

    def inside(self, points) -> np.ndarray:
        """True for points inside the closed surface."""
        q = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3)).copy()
        # off any edge or vertex the ray could graze exactly: an irrational nudge far below any tolerance
        q[:, 0] += 1.1e-9 * math.sqrt(2.0) * self.scale
        q[:, 1] += 0.9e-9 * math.sqrt(3.0) * self.scale
        out = np.zeros(len(q), dtype=np.bool_)
        ray_parity(q, self.tris, self.start, self.members, self.lo, self.size, self.nx, self.ny, out)
        return out

    def crossing(self, a, b) -> FloatArray:
        """Points where segments from inside ``a`` to outside ``b`` (both (N, 3)) cross the surface."""
        a = np.array(a, dtype=np.float64).reshape(-1, 3)
        b = np.array(b, dtype=np.float64).reshape(-1, 3)
        for _ in range(20):
            m = 0.5 * (a + b)
            ins = self.inside(m)
            a[ins] = m[ins]
            b[~ins] = m[~ins]
        return 0.5 * (a + b)

    def normals(self, points) -> FloatArray:
        """Unit outward normal of the triangle nearest (by centroid) to each point."""
        _, idx = self._tree.query(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        return self._normals[idx]


# ------------------------------------------------------------------ polylines
def polyline_lengths(lines) -> FloatArray:
    """Arc length (mm) of each polyline."""
    return np.array([float(np.linalg.norm(np.diff(x, axis=0), axis=1).sum()) for x in lines])


def resample_polyline(x: FloatArray, n: int) -> FloatArray:
    """``n`` points uniform in arc length along a polyline, from its first point to its last."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], int(n))
    return np.column_stack([np.interp(t, s, x[:, d]) for d in range(3)])


def _max_turn_deg(x: FloatArray, window: float) -> float:
    """Largest angle between successive chords of about ``window`` mm along a polyline."""
    length = float(np.linalg.norm(np.diff(x, axis=0), axis=1).sum())
    k = int(length // window)
    if k < 2:
        return 0.0
    r = resample_polyline(x, k + 1)
    d = np.diff(r, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    c = np.clip(np.einsum("ij,ij->i", d[1:], d[:-1]), -1.0, 1.0)
    return float(np.degrees(np.arccos(c)).max())


def _end_tangent(x: FloatArray, window: float) -> FloatArray:
    """Unit direction of a line fitted (least squares) to the last ``window`` mm of a polyline, pointing out."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x[::-1], axis=0), axis=1))])
    tail = x[::-1][s <= max(window, s[1] if len(s) > 1 else 0.0)]
    if len(tail) < 2:
        tail = x[::-1][:2]
    c = tail - tail.mean(axis=0)
    d = np.linalg.svd(c, full_matrices=False)[2][0]
    if d @ (tail[0] - tail[-1]) < 0:
        d = -d
    return d


@dataclass
class CleanedTracts:
    """Tracts after :func:`clean_tracts`: oriented origin to insertion, ends on the surface where extrapolated.

    Attributes
    ----------
    tracts : Tracts
        The kept tracts.
    kept : ndarray of int
        Their indices in the input.
    extended_mm : ndarray, shape (K, 2)
        How far each was extrapolated at its origin and insertion end (mm).
    end_normals : ndarray, shape (K, 2, 3)
        Outward surface normal at each end (where it reached the surface).
    report : dict
        Counts: read, kept, dropped by reason, truncated, reversed, extrapolated; and the parameters.
    """

    tracts: Tracts
    kept: np.ndarray
    extended_mm: FloatArray
    end_normals: FloatArray
    report: dict


def clean_tracts(tracts: Tracts, mesh, line, *, min_length_mm: float = 10.0, max_turn_deg: float = 30.0,
                 turn_window_mm: float = 5.0, reenter_mm: float = 2.0, extrapolate: bool = True,
                 fit_window_mm: float = 10.0, max_extension: float = 0.5, neighbours: int = 8,
                 max_deviation_deg: float = 30.0, surface: SurfaceTest | None = None) -> CleanedTracts:
    """Truncate, filter, orient and extrapolate tracts against a muscle surface (see the module notes).

    Parameters
    ----------
    tracts : Tracts
    mesh : trimesh.Trimesh
        The closed muscle surface, in the tracts' frame (mm).
    line : array_like, shape (3,)
        The muscle's line of action, origin to insertion: a tract is oriented so that its chord points along it.
    max_extension : float
        Extrapolation at each end is at most this fraction of the tract's length (and at least 2 mm).

    Raises
    ------
    ReconstructionError
        ``TRACTS_OUTSIDE`` when no tract point lies inside the surface (the frames differ: ``.trk``/``.tck``
        are RAS+ mm) and ``TRACTS_NONE_KEPT`` when every tract is dropped (the report's reasons say why).
    """
    line = np.asarray(line, dtype=np.float64)
    line = line / np.linalg.norm(line)
    surf = surface or SurfaceTest(mesh)
    counts = {"leaves_and_reenters": 0, "too_short": 0, "too_curved": 0, "short_of_surface": 0, "outside": 0}
    lens = [len(x) for x in tracts.polylines]
    flags_all = surf.inside(tracts.points())
    if not flags_all.any():
        lo, hi = surf.bounds
        pts = tracts.points()
        raise ReconstructionError(
            f"no tract point lies inside the muscle surface (tracts span {np.round(pts.min(axis=0), 1).tolist()} to "
            f"{np.round(pts.max(axis=0), 1).tolist()} mm, the surface {np.round(lo, 1).tolist()} to "
            f"{np.round(hi, 1).tolist()} mm): put both in one frame (.trk and .tck are read in RAS+ mm)",
            code="TRACTS_OUTSIDE")
    offsets = np.concatenate([[0], np.cumsum(lens)])
    kept, lines, ext, normals = [], [], [], []
    truncated = reversed_ = extrapolated = 0
    for i, x in enumerate(tracts.polylines):
        f = flags_all[offsets[i]:offsets[i + 1]]
        if not f.any():
            counts["outside"] += 1
            continue
        # runs of inside vertices
        edges = np.flatnonzero(np.diff(np.concatenate([[0], f.astype(np.int8), [0]])))
        runs = list(zip(edges[::2], edges[1::2], strict=True))
        seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
        run_len = [float(seg[a:b - 1].sum()) for a, b in runs]
        best = int(np.argmax(run_len))
        if sum(1 for r in run_len if r >= reenter_mm) > 1:
            counts["leaves_and_reenters"] += 1
            continue
        a, b = runs[best]
        y = x[a:b]
        cut = False
        if a > 0:
            y = np.vstack([surf.crossing(x[a:a + 1], x[a - 1:a]), y])
            cut = True
        if b < len(x):
            y = np.vstack([y, surf.crossing(x[b - 1:b], x[b:b + 1])])
            cut = True
        truncated += cut
        length = float(np.linalg.norm(np.diff(y, axis=0), axis=1).sum())
        if length < min_length_mm:
            counts["too_short"] += 1
            continue
        if _max_turn_deg(y, turn_window_mm) > max_turn_deg:
            counts["too_curved"] += 1
            continue
        if (y[-1] - y[0]) @ line < 0:
            y = y[::-1].copy()
            reversed_ += 1
            at_surface = (b < len(x), a > 0)
        else:
            at_surface = (a > 0, b < len(x))
        e = [0.0, 0.0]
        nrm = np.full((2, 3), np.nan)
        if extrapolate:
            reach = max(2.0, max_extension * length)
            ok = True
            for end in (0, 1):
                if at_surface[end]:
                    continue
                z = y if end == 1 else y[::-1]
                d = _end_tangent(z, fit_window_mm)
                tip = z[-1]
                steps = np.linspace(0.0, reach, int(np.ceil(reach / 0.5)) + 1)[1:]
                probe = tip + steps[:, None] * d
                out = ~surf.inside(probe)
                if not out.any():
                    ok = False
                    break
                k = int(np.argmax(out))
                prev = tip if k == 0 else probe[k - 1]
                hit = surf.crossing(prev[None], probe[k:k + 1])[0]
                e[end] = float(np.linalg.norm(hit - tip))
                z = np.vstack([z, hit])
                y = z if end == 1 else z[::-1]
            if not ok:
                counts["short_of_surface"] += 1
                continue
            extrapolated += int(e[0] > 0 or e[1] > 0)
            nrm = surf.normals(np.vstack([y[0], y[-1]]))
        kept.append(i)
        lines.append(np.ascontiguousarray(y))
        ext.append(e)
        normals.append(nrm)
    # direction outliers: a tract's chord against the median chord of its nearest neighbours (by mid point)
    counts["direction_outlier"] = 0
    if len(kept) > neighbours:
        mids = np.array([x[len(x) // 2] for x in lines])
        ch = np.array([x[-1] - x[0] for x in lines])
        ch /= np.linalg.norm(ch, axis=1, keepdims=True)
        _, nb = cKDTree(mids).query(mids, k=neighbours + 1)
        ref = np.median(ch[nb[:, 1:]], axis=1)
        ref /= np.maximum(np.linalg.norm(ref, axis=1, keepdims=True), 1e-300)
        dev = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ch, ref), -1.0, 1.0)))
        good = dev <= max_deviation_deg
        counts["direction_outlier"] = int((~good).sum())
        kept = [k for k, g in zip(kept, good, strict=True) if g]
        lines = [x for x, g in zip(lines, good, strict=True) if g]
        ext = [x for x, g in zip(ext, good, strict=True) if g]
        normals = [x for x, g in zip(normals, good, strict=True) if g]
        extrapolated = int(sum(1 for e in ext if e[0] > 0 or e[1] > 0))
    report = {
        "read": len(tracts), "kept": len(kept), "dropped": {k: v for k, v in counts.items()},
        "truncated_at_surface": int(truncated), "reversed": int(reversed_), "extrapolated": int(extrapolated),
        "extension_mm": _five(np.asarray(ext).ravel()[np.asarray(ext).ravel() > 0]) if ext else None,
        "parameters": {"min_length_mm": min_length_mm, "max_turn_deg": max_turn_deg, "turn_window_mm": turn_window_mm,
                       "reenter_mm": reenter_mm, "extrapolate": bool(extrapolate), "fit_window_mm": fit_window_mm,
                       "max_extension": max_extension, "neighbours": neighbours,
                       "max_deviation_deg": max_deviation_deg},
        "source": dict(tracts.source)}
    if not kept:
        why = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
        raise ReconstructionError(f"every one of {len(tracts)} tracts was dropped ({why}); relax the cleaning limits "
                                  "or check the tracts' frame against the mesh", code="TRACTS_NONE_KEPT")
    kept_tracts = Tracts(lines, [tracts.groups[i] for i in kept], dict(tracts.source),
                         [tracts.ids[i] for i in kept])
    return CleanedTracts(kept_tracts, np.asarray(kept), np.asarray(ext, dtype=np.float64).reshape(-1, 2),
                         np.asarray(normals, dtype=np.float64).reshape(-1, 2, 3), report)


def _five(x: FloatArray) -> dict | None:
    if not len(x):
        return None
    return {"mean": float(np.mean(x)), "median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "max": float(np.max(x))}
