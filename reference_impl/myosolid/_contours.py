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
from typing import Any

import numpy as np

from ._errors import ParameterError, ReconstructionError
from ._typing import ArrayLike, FloatArray

__all__ = ["ContourStack", "slice_mesh", "read_mesh", "loop_area", "loops_at", "SectionAreas", "MULTI_LOOP_POLICIES",
           "BranchedStack", "Join", "slice_branches", "loops_overlap", "FRAGMENT_SHARE", "MIN_BRANCH_LEVELS"]

MULTI_LOOP_POLICIES = ("largest", "refuse")
FRAGMENT_SHARE = 0.1      # branch policy: a loop under this share of its level's largest is a fragment
MAX_BRANCH_LOOPS = 8      # branch policy: more kept loops at one level are refused before the overlap tests
MIN_BRANCH_LEVELS = 3     # branch policy: a branch needs loops at this many levels past the split (tip plane included)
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


class SectionAreas:
    """Areas of the sections of a closed, consistently wound triangle mesh by planes normal to ``axis``.

    No loops are traced: each face the plane crosses gives one segment, oriented along ``axis x normal``,
    and the shoelace sum over the segments (Green's theorem; every loop closes) is the sections' total area
    (holes count negative). Faces are bounded by their extent along the axis once, so each plane only
    touches the faces it crosses. The mesh need not share vertices at seams.
    """

    def __init__(self, vertices: ArrayLike, faces: ArrayLike, axis: int):
        self.tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]           # (F, 3, 3)
        self.axis = int(axis)
        z = self.tri[:, :, self.axis]
        self.lo, self.hi = z.min(axis=1), z.max(axis=1)
        self.eps = 1e-9 * (float(self.hi.max() - self.lo.min()) or 1.0)
        a, b = (self.axis + 1) % 3, (self.axis + 2) % 3
        n = np.cross(self.tri[:, 1] - self.tri[:, 0], self.tri[:, 2] - self.tri[:, 0])
        self.along = np.stack([-n[:, b], n[:, a]], -1)     # (axis x normal) in the plane's (a, b) coordinates
        self.ab = [a, b]

    def __call__(self, h: float) -> float:
        h = float(h)
        while True:
            near = np.flatnonzero((self.lo <= h + self.eps) & (self.hi >= h - self.eps))
            d = self.tri[near, :, self.axis] - h
            if not np.any(np.abs(d) < self.eps):
                break
            h += 7.3 * self.eps   # a vertex on the plane: nudge the plane (its faces taken anew), as loops_at does
        up = d > 0
        nxt = [1, 2, 0]
        cut = up != up[:, nxt]                                  # edge i joins vertex i and i + 1
        keep = cut.sum(axis=1) == 2
        t2 = self.tri[near[keep]][:, :, self.ab]
        d, cut = d[keep], cut[keep]
        with np.errstate(divide="ignore", invalid="ignore"):   # edges not cut: t is not finite, and not used
            t = d / (d - d[:, nxt])
            pts = t2 + (t2[:, nxt] - t2) * t[..., None]        # (C, 3 edges, 2)
        first = np.argmax(cut, axis=1)
        second = 2 - np.argmax(cut[:, ::-1], axis=1)
        rows = np.arange(len(pts))
        p, q = pts[rows, first], pts[rows, second]
        flip = np.einsum("ij,ij->i", q - p, self.along[near[keep]]) < 0
        p[flip], q[flip] = q[flip], p[flip].copy()
        return abs(0.5 * float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1])))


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
    if not getattr(mesh, "is_watertight", False):    # a mesh given as an object, not read by read_mesh
        raise ReconstructionError("the mesh is not closed (watertight: every edge shared by exactly two "
                                  "triangles); contours need a closed surface", code="MESH_NOT_CLOSED")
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
class Join:
    """Where one part's end loop parts into several parts' loops (going away from it).

    ``parent`` and ``children`` index the parts of a :class:`BranchedStack`: 0 is the trunk, ``i`` is
    ``branches[i - 1]``. ``height`` is the parent's level there (mm), the plane its cap lies in.
    """

    parent: int
    children: list[int]
    height: float


@dataclass
class BranchedStack:
    """A stack that splits: parts of one loop a level, joined where one part's end loop parts into several.

    Attributes
    ----------
    trunk : ContourStack
        The root part's levels, in increasing height.
    branches : list of ContourStack
        The other parts, each in increasing distance from the join it hangs from; a part comes after
        the parts it is joined to at its ends (its parents).
    split_height : float
        The trunk's level at its first join (mm).
    trunk_end : {"low", "high"}
        The end of the axis the trunk holds, against the parts of its first join.
    events : list of dict
        Fragments dropped and branches too short to keep, level by level.
    joins : list of Join
        Every join: the trunk's first, then in the order of the parts.
    """

    trunk: ContourStack
    branches: list[ContourStack]
    split_height: float
    trunk_end: str
    events: list[dict] = field(default_factory=list)
    joins: list[Join] = field(default_factory=list)


def _centroid(loop: FloatArray, axis: int) -> FloatArray:
    return np.delete(np.asarray(loop).mean(axis=0), axis)


def loops_overlap(a: FloatArray, b: FloatArray, axis: int) -> bool:
    """Whether two loops of neighbouring levels overlap in projection along the axis (a vertex of either
    inside the other)."""
    from matplotlib.path import Path as _Path

    pa, pb = np.delete(np.asarray(a), axis, axis=1), np.delete(np.asarray(b), axis, axis=1)
    return bool(_Path(pa).contains_points(pb).any() or _Path(pb).contains_points(pa).any())


def _tip(v, edges, face_edges, axis: int, last: tuple[float, FloatArray], beyond: float, steps: int = 10):
    """The last height between a chain's last level and ``beyond`` (where it has no loop) at which a loop
    overlaps the chain's last loop: bisection."""
    lo, hi = last[0], beyond
    ref = last[1]
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        loops = loops_at(v, edges, face_edges, axis, float(mid))
        if any(loops_overlap(lp, ref, axis) for lp in loops):
            lo = mid
        else:
            hi = mid
    return lo


def slice_branches(mesh, spacing: float, *, axis: str = "z", end_offset: float = 0.5) -> BranchedStack:
    """Slice a closed mesh that may split into branches (heads): the ``branch`` policy.

    Loops under ``FRAGMENT_SHARE`` of their level's largest are fragments (dropped, reported). Loops of
    neighbouring levels that overlap (in projection along the axis) belong together. A run of levels where one
    loop follows one loop is a part; a join is where one part's end loop overlaps two or more loops of the next
    level (a split, going away from it), the parts starting there its children. A trunk may split into
    branches, a branch split again, a part split at both its ends (heads at the origin, slips at the insertion)
    and parts split and merge back around a hole (a part then hangs from two joins); sections that split and
    merge between the same two levels, a loop joined to nothing, or parts that each hang from another's join
    in a ring are refused. At each join a plane is added ``end_offset`` short of the crotch
    (the last height where one loop holds all the children), unless within a quarter of ``spacing`` of the
    parent's last level, so that the children start close to where they part; a part that ends before the mesh
    does gets a plane ``end_offset`` inside its tip. A branch ending free with fewer than ``MIN_BRANCH_LEVELS``
    levels is dropped (reported), and a join left with one child is no join (the two parts are one). The trunk
    is, of the parts that hang from no join, the largest by volume (its sections' areas integrated along the
    axis). Without a join, ``branches`` is empty and ``trunk`` holds the largest loop of every level.

    Raises
    ------
    ReconstructionError
        ``CONTOUR_BRANCHING_UNSUPPORTED`` where the sections merge back, split and merge at once, hold a
        loop joined to no part, or a part that splits has fewer than 3 levels; ``CONTOUR_TOO_FEW`` as
        :func:`slice_mesh`.
    """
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
    if len(levels) < 3:
        raise ReconstructionError(f"only {len(levels)} planes cut the mesh; need at least 3", code="CONTOUR_TOO_FEW")

    def unsupported(msg: str):
        return ReconstructionError(f"{msg}; parts joined where the sections split (a trunk into branches, which "
                                   "may split again or merge back) are supported; use --multi-loop largest to keep "
                                   "the largest loop",
                                   code="CONTOUR_BRANCHING_UNSUPPORTED")

    crowded = next(((h, len(lps)) for h, lps in levels if len(lps) > MAX_BRANCH_LOOPS), None)
    if crowded is not None:     # a limit before the pairwise overlap tests
        raise unsupported(f"{axis} = {crowded[0]:.1f} mm cuts {crowded[1]} loops of comparable size (more than "
                          f"{MAX_BRANCH_LOOPS})")
    n = len(levels)
    ov = [np.array([[loops_overlap(x, y, a) for y in levels[i + 1][1]] for x in levels[i][1]], dtype=bool)
          for i in range(n - 1)]

    def ups(i: int, j: int) -> list[int]:
        return [int(k) for k in np.flatnonzero(ov[i][j])] if i < n - 1 else []

    def downs(i: int, j: int) -> list[int]:
        return [int(k) for k in np.flatnonzero(ov[i - 1][:, j])] if i > 0 else []

    if not any(m.sum(axis=1).max(initial=0) > 1 or m.sum(axis=0).max(initial=0) > 1 for m in ov):
        # no split: a level with several loops keeps its largest (the others are pieces seen at few levels)
        largest = [(h, lps[:1]) for h, lps in levels]
        for h, lps in levels:
            if len(lps) > 1:
                events.append({"height_mm": h, "loops": len(lps), "policy": "branch too short",
                               "dropped_area_mm2": float(sum(abs(loop_area(lp, a)) for lp in lps[1:]))})
        return BranchedStack(_single(largest, a, events), [], float("nan"), "low", events)
    for i, m in enumerate(ov):
        for j, k in zip(*np.nonzero(m), strict=True):
            if m[j].sum() > 1 and m[:, k].sum() > 1:
                raise unsupported(f"the sections split and merge at once between {axis} = {levels[i][0]:.1f} and "
                                  f"{levels[i + 1][0]:.1f} mm")
    # parts: runs where one loop follows one loop (found bottom up); joins where a part's end loop parts
    seg_of: dict[tuple[int, int], int] = {}
    nodes: list[list[tuple[int, int]]] = []
    for i in range(n):
        for j in range(len(levels[i][1])):
            if (i, j) in seg_of:
                continue
            run, x = [(i, j)], (i, j)
            seg_of[x] = len(nodes)
            while len(ups(*x)) == 1 and len(downs(x[0] + 1, ups(*x)[0])) == 1:
                x = (x[0] + 1, ups(*x)[0])
                run.append(x)
                seg_of[x] = len(nodes)
            nodes.append(run)
    joins: list[dict] = []      # {"parent", "children", "side"}: side "high" where the children lie above
    for s, run in enumerate(nodes):
        for side, (i, j), nb, step in (("high", run[-1], ups, 1), ("low", run[0], downs, -1)):
            kids = nb(i, j)
            if len(kids) > 1:
                joins.append({"parent": s, "children": [seg_of[(i + step, k)] for k in kids], "side": side})
    first_end = "low" if joins[0]["side"] == "high" else "high"    # the first split's parent's end
    # connected: every part joined to the others (a loop of parts, around a hole, is allowed)
    adj: dict[Any, set] = {("s", s): set() for s in range(len(nodes))}
    for q, jn in enumerate(joins):
        adj[("j", q)] = {("s", c) for c in [jn["parent"], *jn["children"]]}
        for c in [jn["parent"], *jn["children"]]:
            adj[("s", c)].add(("j", q))
    seen, todo = {("s", 0)}, [("s", 0)]
    while todo:
        for y in adj[todo.pop()] - seen:
            seen.add(y)
            todo.append(y)
    if len(seen) < len(adj):
        lone = next(nodes[s][0] for s in range(len(nodes)) if ("s", s) not in seen)
        raise unsupported(f"a loop at {axis} = {levels[lone[0]][0]:.1f} mm belongs to no part joined to the others "
                          "(a separate piece)")
    segs: list[list[tuple[float, Any]]] = [[(levels[i][0], levels[i][1][j]) for i, j in run] for run in nodes]
    added: set[float] = set()       # the planes added at crotches and tips (not the mesh's levels)
    # the crotch: the last height before the children's first level where one loop still holds them all
    # (bisection); the parent ends end_offset short of it, so the children start close to where they part
    for jn in joins:
        p, high = jn["parent"], jn["side"] == "high"
        end_h = segs[p][-1 if high else 0][0]
        lo_h, hi_h = end_h, segs[jn["children"][0]][0 if high else -1][0]
        firsts = [segs[c][0 if high else -1][1] for c in jn["children"]]
        for _ in range(10):
            mid = 0.5 * (lo_h + hi_h)
            one = [lp for lp in loops_at(v, edges, face_edges, a, float(mid))
                   if all(loops_overlap(lp, f, a) for f in firsts)]
            if one:
                lo_h = mid
            else:
                hi_h = mid
        crotch = lo_h - end_offset if high else lo_h + end_offset
        if abs(crotch - end_h) > 0.25 * spacing:
            got = [lp for lp in loops_at(v, edges, face_edges, a, float(crotch))
                   if all(loops_overlap(lp, f, a) for f in firsts)]
            if got:
                lvl = (float(crotch), max(got, key=lambda lp: abs(loop_area(lp, a))))
                segs[p] = [*segs[p], lvl] if high else [lvl, *segs[p]]
                added.add(lvl[0])
    # a part that ends before the mesh does: a plane end_offset inside its tip, the loop there overlapping its last
    joined_ends = {(jn["parent"], jn["side"]) for jn in joins} | {
        (c, "low" if jn["side"] == "high" else "high") for jn in joins for c in jn["children"]}
    for s, run in enumerate(nodes):
        for side, beyond in (("high", run[-1][0] + 1), ("low", run[0][0] - 1)):
            if (s, side) in joined_ends or not 0 <= beyond < n:
                continue
            last_h, last = segs[s][-1] if side == "high" else segs[s][0]
            tip_h = _tip(v, edges, face_edges, a, (last_h, last), levels[beyond][0])
            h = tip_h - end_offset if side == "high" else tip_h + end_offset
            if abs(h - last_h) > 0.25 * spacing:
                got = [lp for lp in loops_at(v, edges, face_edges, a, float(h)) if loops_overlap(lp, last, a)]
                if got:
                    lvl = (float(h), max(got, key=lambda lp: abs(loop_area(lp, a))))
                    segs[s] = [*segs[s], lvl] if side == "high" else [lvl, *segs[s]]
                    added.add(lvl[0])
    # branches ending free with too few levels are dropped; a join left with one child joins two parts into one
    alive = set(range(len(segs)))
    changed = True
    while changed:
        changed = False
        for jn in joins:
            for c in list(jn["children"]):
                leaf = sum(c == o["parent"] or c in o["children"] for o in joins) == 1
                if leaf and len(segs[c]) < MIN_BRANCH_LEVELS:
                    near = segs[c][0] if jn["side"] == "high" else segs[c][-1]
                    events.append({"height_mm": near[0], "levels": len(segs[c]), "policy": "branch too short",
                                   "dropped_area_mm2": float(sum(abs(loop_area(lp, a)) for _, lp in segs[c]))})
                    jn["children"].remove(c)
                    alive.discard(c)
                    changed = True
        for jn in list(joins):
            if len(jn["children"]) > 1:
                continue
            joins.remove(jn)
            changed = True
            p = jn["parent"]
            if jn["children"]:     # the parent and its one child are one part (the child's joins become its)
                c = jn["children"][0]
                segs[p] = [*segs[p], *segs[c]] if jn["side"] == "high" else [*segs[c], *segs[p]]
                alive.discard(c)
                for o in joins:
                    o["parent"] = p if o["parent"] == c else o["parent"]
                    o["children"] = [p if x == c else x for x in o["children"]]
    for jn in joins:    # after the drops: a short run between two splits may have become part of a longer one
        p = jn["parent"]
        own = sum(h not in added for h, _ in segs[p])
        if own < 3:
            h = segs[p][-1 if jn["side"] == "high" else 0][0]
            raise unsupported(f"the part before the split at {axis} = {h:.1f} mm has {own} level(s) (need 3)")
    if not joins:
        rest = next(iter(alive))
        return BranchedStack(_single([(h, [lp]) for h, lp in segs[rest]], a, events), [], float("nan"), first_end,
                             events)
    # the trunk: the largest of the parts hanging from no join; then each part once all its parents are placed
    def size(s: int) -> float:     # volume: the sections' areas integrated along the axis (trapezoids)
        hs, ar = np.array([h for h, _ in segs[s]]), np.array([abs(loop_area(lp, a)) for _, lp in segs[s]])
        return float(np.sum(0.5 * (ar[1:] + ar[:-1]) * np.abs(np.diff(hs))))

    def by_area(jn: dict) -> list[int]:     # the children of a join by their loop there, largest first
        near = [(segs[c][0] if jn["side"] == "high" else segs[c][-1])[1] for c in jn["children"]]
        areas = [-abs(loop_area(lp, a)) for lp in near]
        return [jn["children"][i] for i in np.argsort(areas, kind="stable")]

    parents = {s: [jn for jn in joins if s in jn["children"]] for s in alive}
    sources = sorted((s for s in alive if not parents[s]), key=lambda s: -size(s))
    placed: list[int] = []
    queue = list(sources)
    while queue:
        s = queue.pop(0)
        placed.append(s)
        for jn in joins:
            if jn["parent"] == s:
                for c in by_area(jn):
                    if c not in placed and c not in queue and all(o["parent"] in placed for o in parents[c]):
                        queue.append(c)
    if len(placed) < len(alive):     # parts that each hang from another's split, in a ring: no order to fit them
        hs = sorted(segs[s][0][0] for s in alive if s not in placed)
        raise unsupported(f"the parts between {axis} = {hs[0]:.1f} and {hs[-1]:.1f} mm each hang from another's split "
                          "in a ring, so none can be fitted first")
    pos = {s: k for k, s in enumerate(placed)}
    root = placed[0]

    def stack(s: int) -> ContourStack:
        up = not parents[s] or parents[s][0]["side"] == "high"     # away from its (first) parent's join
        lv = segs[s] if up else segs[s][::-1]
        return ContourStack([lp for _, lp in lv], np.array([h for h, _ in lv]), a, events)

    out_joins = [Join(pos[s], [pos[c] for c in by_area(jn)], segs[s][-1 if jn["side"] == "high" else 0][0])
                 for s in placed for jn in joins if jn["parent"] == s]
    first = next(jn for jn in joins if jn["parent"] == root)
    return BranchedStack(_single([(h, [lp]) for h, lp in segs[root]], a, events), [stack(s) for s in placed[1:]],
                         out_joins[0].height, "low" if first["side"] == "high" else "high", events, out_joins)


def _single(levels, axis: int, events) -> ContourStack:
    hs = np.array([h for h, _ in levels])
    o = np.argsort(hs)
    return ContourStack([levels[i][1][0] for i in o], hs[o], axis, events)
