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

__all__ = ["ContourStack", "slice_mesh", "read_mesh", "loop_area", "loops_at", "MULTI_LOOP_POLICIES",
           "BranchedStack", "slice_branches", "FRAGMENT_SHARE", "MIN_BRANCH_LEVELS"]

MULTI_LOOP_POLICIES = ("largest", "refuse")
FRAGMENT_SHARE = 0.1      # branch policy: a loop under this share of its level's largest is a fragment
MIN_BRANCH_LEVELS = 2     # branch policy: a branch needs loops at this many levels past the split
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


def _levels(mesh, spacing: float, axis: str, end_offset: float):
    """Vertices, edges, face edges and the slice heights (see :func:`slice_mesh`), checked."""
    if axis not in _AXES:
        raise ParameterError(f"axis: got {axis!r}; need one of x, y, z")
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
    return v, np.asarray(mesh.edges_unique), np.asarray(mesh.faces_unique_edges), heights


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
    if multi_loop not in MULTI_LOOP_POLICIES:
        raise ParameterError(f"multi_loop: got {multi_loop!r}; need one of {', '.join(MULTI_LOOP_POLICIES)}")
    a = _AXES[axis]
    v, edges, face_edges, heights = _levels(mesh, spacing, axis, end_offset)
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


@dataclass
class BranchedStack:
    """A stack that splits: one loop a level on the trunk's side, one chain of loops per branch past it.

    Attributes
    ----------
    trunk : ContourStack
        The single-loop levels, in increasing height; its level nearest the branches is the split level.
    branches : list of ContourStack
        Each branch's loops from the first level past the split on, in increasing distance from it.
    split_height : float
        The trunk's level nearest the branches (mm).
    trunk_end : {"low", "high"}
        The end of the axis the trunk holds.
    events : list of dict
        Fragments dropped and branches too short to keep, level by level.
    """

    trunk: ContourStack
    branches: list[ContourStack]
    split_height: float
    trunk_end: str
    events: list[dict] = field(default_factory=list)


def _centroid(loop: FloatArray, axis: int) -> FloatArray:
    return np.delete(np.asarray(loop).mean(axis=0), axis)


def slice_branches(mesh, spacing: float, *, axis: str = "z", end_offset: float = 0.5) -> BranchedStack:
    """Slice a closed mesh that may split into branches (heads): the ``branch`` multi-loop policy.

    Loops under ``FRAGMENT_SHARE`` of their level's largest are fragments (dropped, reported). Past the
    last level with one loop, each loop of the next level starts a branch, followed level by level by the
    nearest centroid (one loop per branch; a branch may end, none may start or merge). A branch with loops
    at fewer than ``MIN_BRANCH_LEVELS`` levels is dropped (reported); with fewer than two branches left
    the stack does not split (``branches`` is empty and ``trunk`` holds every level, the kept branch's
    loops included).

    Raises
    ------
    ReconstructionError
        ``CONTOUR_BRANCHING_UNSUPPORTED`` where the loops split at both ends, split again inside a
        branch or merge back (a handle); ``CONTOUR_TOO_FEW`` as :func:`slice_mesh`.
    """
    from scipy.optimize import linear_sum_assignment

    a = _AXES.get(axis, -1)
    v, edges, face_edges, heights = _levels(mesh, spacing, axis, end_offset)
    events: list[dict] = []
    levels: list[tuple[float, list[FloatArray]]] = []
    for h in heights:
        loops = loops_at(v, edges, face_edges, a, float(h))
        if not loops:
            continue
        areas = np.array([abs(loop_area(lp, a)) for lp in loops])
        keep = areas >= FRAGMENT_SHARE * areas.max()
        if not keep.all():
            events.append({"height_mm": float(h), "loops": len(loops), "dropped_area_mm2": float(areas[~keep].sum()),
                           "kept_loops": int(keep.sum()), "policy": "fragment"})
        order = np.argsort(-areas[keep], kind="stable")
        levels.append((float(h), [loops[i] for i in np.flatnonzero(keep)[order]]))
    counts = [len(lv[1]) for lv in levels]
    if len(levels) < 3:
        raise ReconstructionError(f"only {len(levels)} planes cut the mesh; need at least 3", code="CONTOUR_TOO_FEW")
    if counts[0] > 1 and counts[-1] > 1:
        raise ReconstructionError(
            f"the mesh splits at both ends ({axis} = {levels[0][0]:.1f} and {levels[-1][0]:.1f} mm have "
            f"{counts[0]} and {counts[-1]} loops): one trunk with branches at one end is supported; use "
            "--multi-loop largest to keep the largest loop", code="CONTOUR_BRANCHING_UNSUPPORTED")
    trunk_end = "low" if counts[0] == 1 else "high"
    seq = levels if trunk_end == "low" else levels[::-1]
    first = next((i for i, c in enumerate(counts if trunk_end == "low" else counts[::-1]) if c > 1), None)

    def single(lv):
        hs = np.array([h for h, _ in lv])
        o = np.argsort(hs)
        return ContourStack([lv[i][1][0] for i in o], hs[o], a, events)

    if first is None:
        return BranchedStack(single(levels), [], float("nan"), trunk_end, events)
    if first < 3:
        raise ReconstructionError(
            f"the mesh splits {first} level(s) from its {trunk_end} end ({axis} = {seq[first][0]:.1f} mm): the trunk "
            "needs at least 3 levels of one loop; use --multi-loop largest", code="CONTOUR_BRANCHING_UNSUPPORTED")
    chains: list[list[tuple[float, FloatArray]]] = [[(seq[first][0], lp)] for lp in seq[first][1]]
    alive = list(range(len(chains)))
    for h, loops in seq[first + 1:]:
        if len(loops) > len(alive):
            raise ReconstructionError(
                f"at {axis} = {h:.1f} mm the branches have {len(loops)} loops where the level before had "
                f"{len(alive)}: a branch that splits again or a handle; use --multi-loop largest",
                code="CONTOUR_BRANCHING_UNSUPPORTED")
        prev = np.array([_centroid(chains[c][-1][1], a) for c in alive])
        here = np.array([_centroid(lp, a) for lp in loops])
        rows, cols = linear_sum_assignment(np.linalg.norm(prev[:, None] - here[None], axis=-1))
        nxt = []
        for r, c in zip(rows, cols, strict=True):
            chains[alive[r]].append((h, loops[c]))
            nxt.append(alive[r])
        alive = sorted(nxt)
    kept = [ch for ch in chains if len(ch) >= MIN_BRANCH_LEVELS]
    for ch in chains:
        if len(ch) < MIN_BRANCH_LEVELS:
            events.append({"height_mm": ch[0][0], "levels": len(ch), "policy": "branch too short",
                           "dropped_area_mm2": float(sum(abs(loop_area(lp, a)) for _, lp in ch))})
    trunk = [(h, lps[:1]) for h, lps in seq[:first]]
    if len(kept) < 2:
        rest = [(h, [lp]) for h, lp in (kept[0] if kept else [])]
        return BranchedStack(single(trunk + rest), [], float("nan"), trunk_end, events)
    branches = [ContourStack([lp for _, lp in ch], np.array([h for h, _ in ch]), a, events) for ch in kept]
    return BranchedStack(single(trunk), branches, float(seq[first - 1][0]), trunk_end, events)
