"""Axial contours from data: slicing a closed surface mesh into loops, with a reported multi-loop policy.

A plane cuts a closed triangle mesh in closed loops. Each crossing edge gives
one point (computed once per edge, so neighbouring faces agree exactly) and each
crossing face joins its two crossing edges; following those links gives the
loops. A level with several loops (a split origin, a handle) is resolved by a
documented policy — keep the largest loop, or refuse — and every level where
it acted is reported.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ._errors import ParameterError, ReconstructionError
from ._typing import FloatArray

__all__ = ["ContourStack", "slice_mesh", "read_mesh", "loop_area", "loops_at", "MULTI_LOOP_POLICIES"]

MULTI_LOOP_POLICIES = ("largest", "refuse")
_AXES = {"x": 0, "y": 1, "z": 2}


MESH_LIMITS = {"bytes": 512 * 1024 * 1024}


def _read_capped(fh, limit: int, path) -> bytes:
    """At most ``limit`` bytes from a (decompressing) stream, read in chunks: a small file that inflates past
    the limit is refused before it fills memory."""
    chunks: list[bytes] = []
    total = 0
    while True:
        b = fh.read(1 << 22)
        if not b:
            return b"".join(chunks)
        total += len(b)
        if total > limit:
            raise ReconstructionError(f"{path}: the mesh inflates past {limit} bytes", code="MESH_TOO_LARGE")
        chunks.append(b)


def read_mesh(path):
    """Read a closed triangle mesh (STL, OBJ, PLY, ... and the same compressed with xz or gzip).

    Refused with a code: ``MESH_TOO_LARGE`` (over 512 MiB, compressed or not), ``MESH_UNREADABLE``,
    ``MESH_EMPTY``, ``MESH_NOT_FINITE`` (NaN or infinite vertices), ``MESH_NOT_CLOSED`` and
    ``MESH_MULTIPLE_BODIES`` (more than one connected piece: reconstruct each on its own).
    """
    import gzip
    import lzma
    from pathlib import Path

    import trimesh

    p = Path(path)
    name = p.name.lower()
    openers: dict[str, Callable[[Path], io.BufferedIOBase]] = {".xz": lzma.open, ".gz": gzip.open}
    opener = openers.get(p.suffix.lower())
    try:
        if opener is not None:
            with opener(p) as fh:
                data = _read_capped(fh, MESH_LIMITS["bytes"], path)
            kind = Path(name[: -len(p.suffix)]).suffix.lstrip(".") or "stl"
        else:
            with open(p, "rb") as fh:
                data = _read_capped(fh, MESH_LIMITS["bytes"], path)
            kind = p.suffix.lstrip(".").lower()
        mesh = trimesh.load(trimesh.util.wrap_as_stream(data), file_type=kind, force="mesh", process=False)
    except ReconstructionError:
        raise
    except (OSError, EOFError, lzma.LZMAError) as exc:
        raise ReconstructionError(f"{path}: cannot read the mesh ({exc})", code="MESH_UNREADABLE") from None
    except Exception as exc:  # trimesh raises many kinds on bad files
        raise ReconstructionError(f"{path}: not a mesh trimesh can read ({type(exc).__name__}: {exc})",
                                  code="MESH_UNREADABLE") from None
    assert isinstance(mesh, trimesh.Trimesh)  # force="mesh" makes trimesh.load return one (typed as any Geometry)
    if len(mesh.faces) == 0:
        raise ReconstructionError(f"{path}: the mesh has no triangles", code="MESH_EMPTY")
    if not np.all(np.isfinite(mesh.vertices)):   # before processing, which would drop them silently
        raise ReconstructionError(f"{path}: {int((~np.isfinite(mesh.vertices)).any(axis=1).sum())} vertices are not "
                                  "finite numbers", code="MESH_NOT_FINITE")
    mesh.process()
    if not mesh.is_watertight:
        raise ReconstructionError(f"{path}: the mesh is not closed (watertight); contours need a closed surface",
                                  code="MESH_NOT_CLOSED")
    if mesh.body_count > 1:
        raise ReconstructionError(f"{path}: the mesh has {mesh.body_count} separate pieces; reconstruct one muscle "
                                  "surface at a time", code="MESH_MULTIPLE_BODIES")
    return mesh


def loop_area(loop: FloatArray, axis: int) -> float:
    """Signed area of a planar loop projected along ``axis`` (positive counter-clockwise seen from +axis)."""
    a, b = [(axis + 1) % 3, (axis + 2) % 3]
    x, y = loop[:, a], loop[:, b]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def loops_at(vertices, edges, face_edges, axis: int, h: float) -> list[FloatArray]:
    d = vertices[:, axis] - h
    span = float(np.ptp(vertices[:, axis])) or 1.0
    eps = 1e-9 * span
    while np.any(np.abs(d) < eps):  # a vertex on the plane: nudge the plane, not the mesh
        h += 7.3 * eps
        d = vertices[:, axis] - h
    d0, d1 = d[edges[:, 0]], d[edges[:, 1]]
    cross = (d0 > 0) != (d1 > 0)
    if not np.any(cross):
        return []
    t = d0[cross] / (d0[cross] - d1[cross])
    p0, p1 = vertices[edges[cross, 0]], vertices[edges[cross, 1]]
    pts = p0 + (p1 - p0) * t[:, None]
    pts[:, axis] = h
    node = np.full(edges.shape[0], -1, dtype=np.int64)
    node[cross] = np.arange(int(cross.sum()))
    fe = node[face_edges]                       # (F, 3) crossing-edge node per face edge, -1 if none
    hit = (fe >= 0).sum(axis=1) == 2
    pairs = np.sort(fe[hit], axis=1)[:, 1:]     # the two crossing edges of each crossing face
    n = pts.shape[0]
    nbr = np.full((n, 2), -1, dtype=np.int64)
    fill = np.zeros(n, dtype=np.int64)
    for a, b in pairs:
        nbr[a, fill[a]] = b
        fill[a] += 1
        nbr[b, fill[b]] = a
        fill[b] += 1
    seen = np.zeros(n, dtype=bool)
    loops = []
    for start in range(n):
        if seen[start]:
            continue
        order = [start]
        seen[start] = True
        prev, cur = start, nbr[start, 0]
        while cur != start and cur >= 0 and not seen[cur]:
            order.append(cur)
            seen[cur] = True
            nxt = nbr[cur, 0] if nbr[cur, 0] != prev else nbr[cur, 1]
            prev, cur = cur, nxt
        if len(order) >= 3:
            loops.append(pts[order])
    return loops


@dataclass
class ContourStack:
    """Closed contours, one per level, ordered along the stack axis.

    Attributes
    ----------
    contours : list of ndarray, shape (M_i, 3)
        Closed loops (first point not repeated), any number of points each.
    heights : ndarray, shape (K,)
        Level of each contour along ``axis`` (mm).
    axis : int
    events : list of dict
        What the multi-loop policy did, level by level.
    """

    contours: list[FloatArray]
    heights: FloatArray
    axis: int = 2
    events: list[dict] = field(default_factory=list)


def slice_mesh(mesh, spacing: float, *, axis: str = "z", end_offset: float = 0.5,
               multi_loop: str = "largest") -> ContourStack:
    """Slice a closed mesh into axial contours.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed (watertight) surface, mm.
    spacing : float
        Distance between planes (mm). Planes sit at multiples of ``spacing``
        inside the mesh's extent; two more planes sit ``end_offset`` mm inside
        each end, so the solid closes just short of the tips (its end caps are
        those two contours' planes).
    axis : {"x", "y", "z"}
    multi_loop : {"largest", "refuse"}
        A level with several loops keeps its largest loop (and the report says
        how much area was dropped) or refuses with code ``CONTOUR_MULTI_LOOP``.

    Returns
    -------
    ContourStack
    """
    if axis not in _AXES:
        raise ParameterError(f"axis: got {axis!r}; need one of x, y, z")
    if multi_loop not in MULTI_LOOP_POLICIES:
        raise ParameterError(f"multi_loop: got {multi_loop!r}; need one of {', '.join(MULTI_LOOP_POLICIES)}")
    spacing = float(spacing)
    if not np.isfinite(spacing) or spacing <= 0:
        raise ParameterError(f"spacing: got {spacing}; need a positive number of mm")
    a = _AXES[axis]
    v = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = float(v[:, a].min()), float(v[:, a].max())
    if hi - lo < 3 * spacing:
        raise ReconstructionError(f"the mesh is {hi - lo:.1f} mm long along {axis}; need at least 3 spacings "
                                  f"({3 * spacing} mm) for a stack of contours", code="CONTOUR_TOO_FEW")
    inner = np.arange(np.ceil((lo + end_offset) / spacing) * spacing, hi - end_offset, spacing)
    inner = inner[(inner > lo + end_offset + 0.25 * spacing) & (inner < hi - end_offset - 0.25 * spacing)]
    heights = np.concatenate([[lo + end_offset], inner, [hi - end_offset]])
    edges = np.asarray(mesh.edges_unique)
    face_edges = np.asarray(mesh.faces_unique_edges)
    contours, events, keep_h = [], [], []
    for h in heights:
        loops = loops_at(v, edges, face_edges, a, float(h))
        if not loops:
            continue
        areas = np.array([abs(loop_area(lp, a)) for lp in loops])
        if len(loops) > 1:
            if multi_loop == "refuse":
                raise ReconstructionError(
                    f"the plane {axis} = {h:.2f} mm cuts the mesh in {len(loops)} loops; the contour method needs "
                    "one loop per level (use --multi-loop largest to keep the largest)", code="CONTOUR_MULTI_LOOP")
            best = int(np.argmax(areas))
            events.append({"height_mm": float(h), "loops": len(loops), "kept_area_mm2": float(areas[best]),
                           "dropped_area_mm2": float(areas.sum() - areas[best]), "policy": "largest"})
            loops, areas = [loops[best]], areas[best:best + 1]
        contours.append(loops[0])
        keep_h.append(float(h))
    if len(contours) < 3:
        raise ReconstructionError(f"only {len(contours)} planes cut the mesh; need at least 3",
                                  code="CONTOUR_TOO_FEW")
    return ContourStack(contours, np.array(keep_h), a, events)
