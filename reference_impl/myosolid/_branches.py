"""Branched muscles: one solid per part of a splitting contour stack, joined at common points.

A muscle whose sections split (heads merging into one belly, a head splitting again, slips at the insertion,
two halves around a hole) is sliced by the ``branch`` policy (:func:`~myosolid._contours.slice_branches`)
into parts (runs of one loop a level) and joins (a part's end loop parting into several). Each part is
fitted as its own solid (the lattice chosen by tolerance, ``_reconstruct.fit_stack``), so each has its own
fibre direction (w, from origin to insertion): the trunk first, then each part once the parts it hangs from
are.

A join: the parent's cap there is its level nearest the children; its fitted rim there is divided
(:func:`split_contour`): each rim point goes to the child whose first loop is nearest, a child at the end
of a row is cut off by a chord, and the rest share a chord (two) or get slices meeting at the centroid of
what is left (three or more). Each piece is that child's contour at the join, in the join's plane and
within the parent's cap, so that the child's cap samples land on it. After the child is fitted, its
samples on each joined cap are inverted into its parent's cap face, moved to the parent's points there
exactly, and the child is refitted once: the parts then coincide at those common points (to rounding),
and the links store the parameter pairs (format 1.1 ``links``, one per parent and child).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.spatial import cKDTree

from ._contours import (
    FRAGMENT_SHARE,
    MIN_BRANCH_LEVELS,
    BranchedStack,
    ContourStack,
    Join,
    loop_area,
    loops_overlap,
    read_mesh,
    slice_branches,
)
from ._cvsf import polygon_centroid_normal
from ._document import CommonPointsLink, Muscle, SolidRecord
from ._errors import ParameterError, ReconstructionError
from ._kernels import one_blas_thread
from ._nesting import invert_on_face
from ._reconstruct import (
    DEFAULT_DEGREE,
    StackFit,
    check_tolerance,
    closest_points,
    contour_muscle,
    fit_stack,
    fit_start,
    lattice_record,
    mirrored,
    origin_end,
    reconstruct_mesh,
    sample_mesh,
    sample_solid_surface,
)
from ._solid import BSplineSolid, sample_residual
from ._tessellate import BoundaryTessellation
from ._typing import FloatArray
from ._version import __version__

__all__ = ["BranchedReconstruction", "reconstruct_branched", "reconstruct_muscle", "split_contour",
           "join_at_cap", "join_at_caps", "branched_muscle", "LINK_GAP_MM"]

LINK_GAP_MM = 1e-9          # what the writer guarantees at the common points (the validator allows 1e-6)
GAP_LOOP_SHARE = 0.5       # between a join and a part's first level, a loop of at least this share of that level's
#                             area (the sections well parted there, not a sliver just parting) is the part's
CORNER_CUT = 0.03           # a child that folds at its join is fitted again with its piece's convex corners cut
#                             this far (times the square root of the piece's area) along each side


@dataclass
class Part:
    id: str
    name: str
    fitted: StackFit
    caps: tuple[float, ...]     # the w of its faces at joins (as child or parent): none of them is outer surface


@dataclass
class BranchedReconstruction:
    """What :func:`reconstruct_branched` made: the trunk and branch solids, their links and the report."""

    parts: list[Part]
    links: list[CommonPointsLink]
    branched: BranchedStack
    report: dict
    mesh: object
    origin: str | None = None
    samples: dict = field(default_factory=dict)

    def records(self) -> dict[str, SolidRecord]:
        out = {}
        for p in self.parts:
            f = p.fitted
            out[p.id] = SolidRecord(p.id, f.solid, name=p.name, fibre_group="whole",
                                    sample_parameters=f.fit.sample_parameters, sample_points=self.samples[p.id],
                                    fit_report=self.report["parts"][p.id])
        return out


def split_contour(loop: FloatArray, children: list[FloatArray], axis: int, *, points: int = 512) -> list[FloatArray]:
    """Divide a closed loop among child loops of the next level: one closed piece per child.

    Each point of the loop (resampled evenly, ``points`` of them) goes to the nearest child; the ends of a
    child's runs are midway between it and the neighbouring runs. A child whose one run lies between two
    runs of the same other child (a head at the end of a row, or the smaller of two) is cut off by the
    chord between its run's ends, and the chord joins those two runs into one; that repeats while a child
    has more than one run. Two children left: each run is closed by the chord between its ends (the pieces
    share it). Three or more (heads around the trunk): each run is closed through the area centroid of what
    the chords left (the hub), so the pieces tile the loop like slices, neighbours sharing the side from their
    common end to the hub.

    Raises ``CONTOUR_BRANCHING_UNSUPPORTED`` where the runs interleave so that no chord separates them, where
    the hub lies outside what is left, or where a child is nearest to none of the loop.
    """
    p = np.asarray(loop, dtype=np.float64)
    seg = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(points) / points * s[-1]
    closed = np.vstack([p, p[:1]])
    dense = np.stack([np.interp(t, s, closed[:, d]) for d in range(3)], -1)
    keep = [d for d in range(3) if d != axis]
    dist = np.stack([cKDTree(np.asarray(c)[:, keep]).query(dense[:, keep])[0] for c in children], -1)
    label = np.argmin(dist, axis=1)
    change = np.flatnonzero(label != np.roll(label, 1))       # index i starts a run (label[i-1] != label[i])

    def unsupported(why: str):
        return ReconstructionError(
            f"the split level's contour cannot be divided among its {len(children)} branches ({why}); use "
            "--multi-loop largest", code="CONTOUR_BRANCHING_UNSUPPORTED")

    if len(set(label[change])) != len(children):
        raise unsupported("a branch is nearest to none of it")
    runs = []                    # [child, its boundary from the start end to the stop end], around the loop
    for j, i in enumerate(change):
        nxt = change[(j + 1) % len(change)]
        start = 0.5 * (dense[i - 1] + dense[i])
        stop = 0.5 * (dense[nxt - 1] + dense[nxt])
        run = dense[i:nxt] if nxt > i else np.vstack([dense[i:], dense[:nxt]])
        runs.append((int(label[i]), np.vstack([start[None], run, stop[None]])))
    step = s[-1] / points

    def segment(x, y):   # the points strictly between x and y, from x, evenly at about the loop's step
        n = max(2, int(np.ceil(np.linalg.norm(y - x) / step)))
        return x[None] + (y - x)[None] * (np.arange(1, n) / n)[:, None]

    pieces: dict[int, FloatArray] = {}
    while len(runs) > len({c for c, _ in runs}):     # a child with several runs: cut off the ears
        labels = [c for c, _ in runs]
        ear = next((k for k, c in enumerate(labels) if labels.count(c) == 1
                    and labels[k - 1] == labels[(k + 1) % len(runs)] != c), None)
        if ear is None:
            raise unsupported("their nearest points interleave")
        runs = runs[ear - 1:] + runs[:ear - 1] if ear else runs[-1:] + runs[:-1]   # before, ear, after, ...
        (a, before), (c, b), (_, after) = runs[:3]
        pieces[c] = np.vstack([b, segment(b[-1], b[0])])
        runs = [(a, np.vstack([before, segment(b[0], b[-1]), after])), *runs[3:]]
    if len(runs) == 1:           # the last child's runs joined around the loop: its boundary closes itself
        pieces[runs[0][0]] = runs[0][1][:-1]
    elif len(runs) == 2:
        for c, b in runs:
            pieces[c] = np.vstack([b, segment(b[-1], b[0])])
    else:                        # the hub: the centroid of what the ears left, which must hold it
        from matplotlib.path import Path as _Path

        rest = np.vstack([b[:-1] for _, b in runs])
        hub = polygon_centroid_normal(rest)[0]
        keep = [d for d in range(3) if d != axis]
        if not _Path(rest[:, keep]).contains_point((float(hub[keep[0]]), float(hub[keep[1]]))):
            raise unsupported("the heads left around the trunk do not surround the centroid of its cap")
        for c, b in runs:
            # the side from an end to the hub is sampled from the end in both pieces that share it
            pieces[c] = np.vstack([b, segment(b[-1], hub), hub[None], segment(b[0], hub)[::-1]])
    return [pieces[c] for c in range(len(children))]


def _cut_corners(piece: FloatArray, axis: int, frac: float = CORNER_CUT,
                 min_turn: float = float(np.radians(35.0))) -> FloatArray:
    """A closed loop with each convex corner (turning by more than ``min_turn``) cut by a chord between the
    points ``frac`` times the square root of its area before and after it along the loop: inside the loop,
    so that the spline through it does not overshoot the corner (out of the parent's cap)."""
    p = np.asarray(piece, dtype=np.float64)
    q = np.delete(p, axis, axis=1)
    n = len(q)
    area2 = float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))
    before, after = q - np.roll(q, 1, axis=0), np.roll(q, -1, axis=0) - q
    cross = before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]
    turn = np.arctan2(np.abs(cross), np.einsum("ij,ij->i", before, after))
    corners = np.flatnonzero((turn > min_turn) & (np.sign(cross) == np.sign(area2)))
    if not corners.size:
        return p
    seg = np.linalg.norm(after, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = cum[-1]
    r = frac * np.sqrt(abs(area2) / 2)

    def at(s: float) -> FloatArray:
        s %= length
        k = min(int(np.searchsorted(cum, s, side="right")) - 1, n - 1)
        t = (s - cum[k]) / max(seg[k], 1e-300)
        return p[k] + t * (p[(k + 1) % n] - p[k])

    off = np.abs(cum[:n, None] - cum[corners][None, :])
    near = np.minimum(off, length - off) <= r * (1 + 1e-9)    # vertices within r of a corner: dropped
    out = []
    at_corner = set(corners.tolist())
    for i in range(n):
        if i in at_corner:
            out += [at(cum[i] - r), at(cum[i] + r)]
        elif not near[i].any():
            out.append(p[i])
    return np.array(out)


def join_at_caps(branch: StackFit, joins) -> tuple:
    """Move a part's samples on its joined caps to its parents' cap faces and refit once.

    ``joins`` holds ``(parent solid, parent cap w, this part's cap w)``, one per parent. Returns ``(solid,
    samples, [(parent parameters, own parameters) per join])``.
    """
    par = branch.fit.sample_parameters
    samples = branch.samples.copy()
    pairs = []
    for parent, parent_w, own_w in joins:
        rows = np.flatnonzero(par[:, 2] == own_w)
        tp = invert_on_face(parent, branch.samples[rows], parent_w)
        samples[rows] = parent.evaluate(tp)
        pairs.append((tp, par[rows].copy()))
    solid = branch.fit.solid(samples, method="partitioned")
    return solid, samples, pairs


def join_at_cap(trunk: BSplineSolid, trunk_cap_w: float, branch: StackFit, branch_cap_w: float):
    """Move a branch's samples on its cap to the trunk's cap face and refit: the common points and the solid.

    Returns ``(branch solid, samples, trunk parameters, branch parameters)``.
    """
    solid, samples, [(tp, bp)] = join_at_caps(branch, [(trunk, trunk_cap_w, branch_cap_w)])
    return solid, samples, tp, bp


def _free_faces(solid: BSplineSolid, caps: tuple[float, ...], res):
    """The solid's boundary tessellation without its joined cap faces (triangles, for distances)."""
    tess = BoundaryTessellation(solid, res)
    w = tess.params[tess.faces][:, :, 2]
    u = tess.params[tess.faces][:, :, 0]
    on_cap = np.isin(w, caps).all(axis=1) & (w == w[:, :1]).all(axis=1) & ~np.all(u == 1.0, axis=1)
    return SimpleNamespace(positions=tess.positions, faces=tess.faces[~on_cap], params=tess.params)


def _union_report(parts: list[Part], mesh, axis: int, n_surface: int, seed: int) -> dict:
    """Two-sided distance between the parts' outer surface (joined caps left out) and the mesh; volumes."""
    free = []
    for p in parts:
        s = p.fitted.solid
        free.append((s, _free_faces(s, p.caps, (4, 8 * s.shape[1], 8 * (s.shape[2] - s.degree[2])))))
    areas = []
    for _, f in free:
        tri = f.positions[f.faces]
        areas.append(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    share = np.array(areas) / sum(areas)
    counts = np.maximum(1, np.round(share * n_surface).astype(int))
    sp = np.vstack([sample_solid_surface(f, s, int(n), seed + i)[0] for i, ((s, f), n) in enumerate(
        zip(free, counts, strict=True))])
    tris = np.vstack([f.positions[f.faces] for _, f in free])
    union = SimpleNamespace(triangles=tris)
    mp = sample_mesh(mesh, n_surface, seed + 101)
    _, d1 = closest_points(mesh, sp)
    _, d2 = closest_points(union, mp)
    both = np.concatenate([d1, d2])

    def stats(d):
        return {"mean_mm": float(d.mean()), "p95_mm": float(np.percentile(d, 95)), "max_mm": float(d.max())}

    vol = float(sum(p.fitted.solid.volume() for p in parts))
    return {"surface_distance": {
                "method": f"about {n_surface} points uniform by area on the parts' outer faces (the joined caps "
                          f"left out) and {n_surface} on the mesh; exact closest points on the other",
                "solid_to_mesh": stats(d1), "mesh_to_solid": stats(d2), "both": stats(both),
                "max_at_height_mm": float(np.vstack([sp, mp])[int(np.argmax(both)), axis])},
            "volume": {"solid_mm3": vol, "mesh_mm3": abs(float(mesh.volume)),
                       "relative_error": vol / abs(float(mesh.volume)) - 1}}


def _picker(chain: ContourStack, joins: list[tuple[float, list[FloatArray]]], axis: int, *, gap_loops: bool = True):
    """The loop of a part at an inserted or measured plane: the loop nearest the part's centroid line
    (fragments never). Between a join it hangs from (height, its siblings' loops nearest it) and its own
    nearest level, only a loop that overlaps that level's and no sibling's (the sections have parted
    there); none at the join's plane itself (the part's cap there is its piece of the parent's)."""
    hs = np.asarray(chain.heights, dtype=np.float64)
    cen = np.array([np.delete(np.asarray(c).mean(axis=0), axis) for c in chain.contours])
    order = np.argsort(hs)
    gaps = []
    for jh, sibs in joins:
        k = int(np.argmin(hs)) if jh < hs.min() else int(np.argmax(hs))
        gaps.append((jh, float(hs[k]), chain.contours[k], sibs))

    def pick(h, loops, areas):
        ok = [i for i, a in enumerate(areas) if a >= FRAGMENT_SHARE * max(areas)]
        want = np.array([np.interp(h, hs[order], cen[order, d]) for d in range(2)])
        d = [np.linalg.norm(np.delete(np.asarray(loops[i]).mean(axis=0), axis) - want) for i in ok]
        best = ok[int(np.argmin(d))]
        for jh, near_h, near, sibs in gaps:
            if h == jh:
                return None
            if (h - jh) * (h - near_h) < 0 and (not gap_loops or not loops_overlap(loops[best], near, axis)
                                                or any(loops_overlap(loops[best], sb, axis) for sb in sibs)
                                                or areas[best] < GAP_LOOP_SHARE * abs(loop_area(near, axis))):
                return None
        return best

    return pick


def _flip(params: FloatArray) -> FloatArray:
    """Parameters of the same points in a mirrored solid, ``(u, 1 - v, 1 - w)`` (v taken into [0, 1))."""
    out = np.array(params, dtype=np.float64)
    out[:, 1] = (1.0 - out[:, 1]) % 1.0
    out[:, 2] = 1.0 - out[:, 2]
    return out


def _mirrored_parts(parts: list[Part], links: list[CommonPointsLink]):
    """The parts seen from the other end of the stacks (each :func:`mirrored`): their caps at the split plane
    and the links follow; a link's ``b_parameters`` are rows of the mirrored branch's sample parameters."""
    from scipy.spatial import cKDTree

    out = [Part(p.id, p.name, mirrored(p.fitted), tuple(1.0 - w for w in p.caps)) for p in parts]
    fits = {p.id: p.fitted for p in out}
    moved = []
    for k in links:
        par = fits[k.b].fit.sample_parameters
        want = _flip(k.b_parameters)
        d, rows = cKDTree(par, boxsize=[2.0, 1.0, 2.0]).query(want)   # v periodic
        if d.max() > 1e-9:
            raise RuntimeError(f"{k.b}: mirrored common points are not its samples ({d.max():.2g} off)")
        moved.append(CommonPointsLink(k.a, k.b, _flip(k.a_parameters), par[rows].copy()))
    return out, moved


def _ordered(contours, heights, axis, events, end: str) -> ContourStack:
    hs = np.asarray(heights, dtype=np.float64)
    o = np.argsort(hs) if end == "low" else np.argsort(-hs)
    return ContourStack([contours[i] for i in o], hs[o], axis, events)


@one_blas_thread()
def reconstruct_branched(mesh, branched: BranchedStack, *, spacing: float, axis: str = "z",
                         tolerance: float | None = None, degree=DEFAULT_DEGREE, n_surface: int = 20000, seed: int = 0,
                         origin: str = "auto", frame: dict | None = None, report: bool = True,
                         progress=None) -> BranchedReconstruction:
    """Fit a trunk and its branches (from :func:`slice_branches`) and join them at common points."""
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    tol = check_tolerance(tolerance, None)
    a = branched.trunk.axis
    end, how_origin, anatomical = origin_end(origin, frame, axis)
    start, how_start = fit_start(frame, axis)       # one fit whichever end is the origin; mirrored after
    split_h = branched.split_height
    stacks = [branched.trunk, *branched.branches]
    joins = branched.joins or [Join(0, list(range(1, len(stacks))), split_h)]   # a stack made without its joins
    ids = ["trunk", *(f"branch-{i}" for i in range(1, len(stacks)))]
    if len(joins) == 1:
        say(f"branches: {len(branched.branches)} past {axis} = {split_h:.1f} mm (the trunk holds the "
            f"{branched.trunk_end} end); orientation: {how_origin} (w = 0); fitted from {how_start}")
    else:
        say(f"branches: a trunk and {len(branched.branches)} branches joined at {len(joins)} splits ("
            + ", ".join(f"{ids[j.parent]} at {axis} = {j.height:.1f} mm into {len(j.children)} "
                        f"{'above' if min(stacks[j.children[0]].heights) > j.height else 'below'}" for j in joins)
            + f"); orientation: {how_origin} (w = 0); fitted from {how_start}")
    for e in branched.events:
        if e.get("policy") == "branch too short" and "levels" in e:
            say(f"branches: one seen at only {e['levels']} level(s) from {axis} = {e['height_mm']:.1f} mm is dropped "
                f"({e['dropped_area_mm2']:.1f} mm^2 of sections left out; it needs {MIN_BRANCH_LEVELS})")

    def named(k: int) -> str:
        return "the trunk" if k == 0 else ids[k]

    def cap_of(stack: ContourStack, h: float, who: str) -> float:
        """The w of a fitted part's face in the plane at height ``h`` (its first or last level)."""
        if stack.heights[0] == h:
            return 0.0
        if stack.heights[-1] == h:
            return 1.0
        raise RuntimeError(f"{who}: no cap at {axis} = {h:g} mm")

    def near_loop(k: int, h: float) -> FloatArray:
        """Part k's loop nearest the plane at height h (its first or last)."""
        return stacks[k].contours[int(np.argmin(np.abs(np.asarray(stacks[k].heights) - h)))]

    def fit_parts(gap_loops: bool):
        """Every part fitted and joined; ``gap_loops``: planes between a join and a part's first level may
        take the part's own loop there (else none)."""
        fitted: list[StackFit] = []
        pieces: dict[tuple[int, int], FloatArray] = {}     # (join, child) -> the child's piece of the parent's rim
        parts: list[Part] = []
        links: list[CommonPointsLink] = []
        gaps: dict[str, float] = {}
        for idx, chain in enumerate(stacks):
            pid = ids[idx]
            mine = [(q, j) for q, j in enumerate(joins) if idx in j.children]   # the joins it hangs from
            others = [h for k, o in enumerate(stacks) if k != idx for h in o.heights]
            alone = not mine and not any(min(chain.heights) < h < max(chain.heights) for h in others)

            def fit(cut: bool, idx=idx, chain=chain, mine=mine, alone=alone, pid=pid) -> StackFit:
                first = [_cut_corners(pieces[(q, idx)], a) if cut else pieces[(q, idx)] for q, _ in mine]
                hangs = [(j.height, [near_loop(c, j.height) for c in j.children if c != idx]) for _, j in mine]
                st = _ordered([*first, *chain.contours], [*(j.height for _, j in mine), *chain.heights], a,
                              branched.events, start)
                return fit_stack(mesh, st, tolerance=tolerance, degree=degree,
                                 pick=None if alone else _picker(chain, hangs, a, gap_loops=gap_loops),
                                 label=f"{pid}: ", say=lambda m, pid=pid: say(f"{pid}: {m}"))

            bf = fit(False)
            caps = []
            if mine:
                for cut in (False, True):
                    own = [cap_of(bf.stack, j.height, pid) for _, j in mine]
                    at = [(fitted[j.parent].solid, cap_of(fitted[j.parent].stack, j.height, ids[j.parent]), w)
                          for (_, j), w in zip(mine, own, strict=True)]
                    solid, smp, pairs = join_at_caps(bf, at)
                    cert = solid.jacobian_certificate()
                    if cert.status == "positive" or (cut and cert.status != "folded"):
                        break
                    if not cut:     # its spline overshot a sharp corner of its piece: cut the corners and fit again
                        how = "folds" if cert.status == "folded" else "is not proven fold-free"
                        say(f"{pid}: joined to {' and '.join(named(j.parent) for _, j in mine)}, it {how} near "
                            f"(u, v, w) = {np.round(cert.where, 3).tolist()}; fitted again with the corners of its "
                            f"cap cut ({100 * CORNER_CUT:g} % of the cap's size)")
                        bf = fit(True)
                else:
                    raise ReconstructionError(f"{pid}: joined to {' and '.join(named(j.parent) for _, j in mine)}, the "
                                              f"solid folds (det J <= 0) near (u, v, w) = "
                                              f"{np.round(cert.where, 3).tolist()}, even with the corners of its cap "
                                              "cut; try --multi-loop largest", code="RECONSTRUCT_FOLDED")
                bf = StackFit(solid, bf.fit, smp, bf.cvsf, bf.stack, cert, bf.choice, bf.tries)
                for (_, j), (tp, bp), w in zip(mine, pairs, own, strict=True):
                    parent = fitted[j.parent].solid
                    gap = float(np.linalg.norm(parent.evaluate(tp) - solid.evaluate(bp), axis=1).max())
                    gaps[f"{ids[j.parent]} -> {pid}"] = gap
                    say(f"{pid}: joined to {named(j.parent)} at {len(tp)} common "
                        f"points, largest gap {gap:.1e} mm")
                    if gap > LINK_GAP_MM:
                        raise ReconstructionError(
                            f"{pid}: the join left a gap of {gap:.2g} mm at the common points (over {LINK_GAP_MM:g} "
                            "mm): the refit did not reproduce its samples", code="RECONSTRUCT_FOLDED")
                    links.append(CommonPointsLink(ids[j.parent], pid, tp, bp))
                    caps.append(w)
            fitted.append(bf)
            for q, j in enumerate(joins):       # the joins it parts at: its fitted rim there divided among the children
                if j.parent != idx:
                    continue
                w = cap_of(bf.stack, j.height, pid)
                caps.append(w)
                vv = np.arange(512) / 512
                rim = bf.solid.evaluate(np.stack([np.ones_like(vv), vv, np.full_like(vv, w)], -1))
                for c, piece in zip(j.children, split_contour(rim, [near_loop(c, j.height) for c in j.children], a),
                                    strict=True):
                    pieces[(q, c)] = piece
            parts.append(Part(pid, "trunk" if idx == 0 else f"branch {idx}", bf, tuple(sorted(set(caps)))))
        return parts, links, gaps

    try:
        parts, links, gaps = fit_parts(True)
    except ReconstructionError as exc:   # a part folds at its join: fitted as before, no plane in the gaps
        if exc.code != "RECONSTRUCT_FOLDED":
            raise
        why = str(exc).split("; try")[0]
        say(f"every part fitted again with no plane between a join and a part's first level ({why})")
        parts, links, gaps = fit_parts(False)
    if start != end:   # the origin at the other end: the same solids, w and v reversed
        parts, links = _mirrored_parts(parts, links)
        say(f"orientation: the parts mirrored (w and v reversed) so that w = 0 is at the {end} end")
        solids = {p.id: p.fitted.solid for p in parts}
        gaps.clear()
        for k in links:
            g = float(np.linalg.norm(solids[k.a].evaluate(k.a_parameters) - solids[k.b].evaluate(k.b_parameters),
                                     axis=1).max())
            gaps[f"{k.a} -> {k.b}"] = g
            if g > LINK_GAP_MM:
                raise ReconstructionError(f"{k.b}: mirrored, the join has a gap of {g:.2g} mm at the "
                                          f"common points (over {LINK_GAP_MM:g} mm)", code="RECONSTRUCT_FOLDED")
    samples = {p.id: p.fitted.samples for p in parts}
    union: dict = {}
    if report:
        say(f"report: measuring the {len(parts)} parts against the mesh ({n_surface} points on each surface)")
        union = _union_report(parts, mesh, a, n_surface, seed)
        d = union["surface_distance"]["both"]
        met = bool(d["p95_mm"] <= tol and d["mean_mm"] <= tol / 3)
        union["tolerance"] = {"tolerance_mm": tol, "target": {"p95_mm": tol, "mean_mm": tol / 3}, "met": met}
        say(f"report: surface distance mean {d['mean_mm']:.3f} mm, p95 {d['p95_mm']:.3f} mm, max {d['max_mm']:.2f} "
            f"mm; volume {100 * union['volume']['relative_error']:+.2f} %; det J "
            f"{', '.join(f'{p.id} {p.fitted.cert.status}' for p in parts)}")
        say(f"tolerance {tol:g} mm (mean {tol / 3:.3g} mm): {'met' if met else 'NOT met'} by the surface distance "
            f"({d['mean_mm']:.3f} / {d['p95_mm']:.3f} mm)")
    per = {}
    for p in parts:
        f = p.fitted
        res, rel = sample_residual(f.solid, f.fit.sample_parameters, samples[p.id])
        per[p.id] = {"generator": f"myosolid {__version__}",
                     "parameters": {"spacing_mm": float(spacing), "axis": axis, "shape": list(f.solid.shape),
                                    "degree": list(f.solid.degree), "multi_loop": "branch", "radial": f.cvsf.radial,
                                    "origin_end": end, "origin_decided": how_origin,
                                    "fit_start": start, "mirrored": start != end,
                                    "lattice": lattice_record(f.choice, tol, f.solid, f.tries)
                                    if f.choice is not None else {},
                                    **({"untangled_sections": f.untangled} if f.untangled else {})},
                     "sample_residual_mm": res, "sample_residual_relative": rel,
                     "jacobian": {"status": f.cert.status, "lower_bound": f.cert.lower_bound,
                                  "min_sampled": f.cert.min_sampled, "where": list(f.cert.where),
                                  "subdivisions": f.cert.refinements},
                     "contours": {"count": len(f.stack.contours), "heights_mm": [float(h) for h in f.stack.heights]}}
    if union:
        per["trunk"]["linked_parts"] = {"surface_distance": union["surface_distance"], "volume": union["volume"],
                                        "tolerance": union["tolerance"]}
    rep = {"generator": f"myosolid {__version__}",
           "parameters": {"spacing_mm": float(spacing), "axis": axis, "degree": list(degree), "multi_loop": "branch",
                          "tolerance_mm": tol, "origin_end": end, "origin_decided": how_origin,
                          "fit_start": start, "mirrored": start != end},
           "branches": len(parts) - 1, "split_height_mm": split_h,
           "joins": [{"parent": ids[j.parent], "children": [ids[c] for c in j.children], "height_mm": j.height}
                     for j in joins],
           "trunk_end": branched.trunk_end, "multi_loop_events": branched.events,
           "link_gaps_mm": gaps, "parts": per, **union,
           "size": {"control_points": int(sum(p.fitted.solid.n_control_points for p in parts)),
                    "mesh_vertices": int(len(mesh.vertices)), "mesh_triangles": int(len(mesh.faces))}}
    say(f"reconstructed {len(parts)} linked solids in {time.perf_counter() - t0:.1f} s")
    return BranchedReconstruction(parts, links, branched, rep, mesh, anatomical, samples)


def reconstruct_muscle(mesh_or_path, *, spacing: float = 10.0, axis: str = "z", multi_loop: str = "branch",
                       progress=None, **kw):
    """Reconstruct a muscle by the ``multi_loop`` policy: ``branch`` (default) fits linked solids where the
    sections split and one solid elsewhere (fragments dropped); ``largest`` and ``refuse`` as
    :func:`~myosolid._reconstruct.reconstruct_mesh`. Returns a ``Reconstruction`` or a
    :class:`BranchedReconstruction`."""
    say = progress or (lambda msg: None)
    if multi_loop == "branch" and kw.get("shape") is None:
        check_tolerance(kw.get("tolerance"), None)   # before any work
    if multi_loop != "branch":
        return reconstruct_mesh(mesh_or_path, spacing=spacing, axis=axis, multi_loop=multi_loop, progress=progress,
                                **kw)
    is_path = isinstance(mesh_or_path, (str, Path))
    mesh = read_mesh(mesh_or_path) if is_path else mesh_or_path
    branched = slice_branches(mesh, spacing, axis=axis)
    if not branched.branches:
        for e in branched.events:
            say(f"contours: {axis} = {e['height_mm']:.1f} mm: {e['policy']} dropped "
                f"({e['dropped_area_mm2']:.1f} mm^2)")
        if branched.events:
            say("contours: the sections do not split into branches: one solid (the largest loop where a level has "
                "several)")
        rec = reconstruct_mesh(mesh, spacing=spacing, axis=axis, multi_loop="largest", progress=progress,
                               stack=branched.trunk, **kw)
        if rec.report:
            rec.report["parameters"]["multi_loop"] = "branch"
            if is_path:     # the mesh was read here once: its file size as reconstruct_mesh reports it
                rec.report["size"]["source_bytes"] = int(Path(mesh_or_path).stat().st_size)
        return rec
    if kw.pop("shape", None) is not None:
        raise ParameterError("shape: a fixed lattice is one solid's, and this mesh branches; give a tolerance, or "
                             "the multi-loop policy largest for one solid")
    say(f"mesh: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, volume {abs(mesh.volume) / 1000:.1f} "
        "cm^3")
    return reconstruct_branched(mesh, branched, spacing=spacing, axis=axis, progress=progress, **kw)


def branched_muscle(rec: BranchedReconstruction, *, source_path, name: str, side: str | None = None,
                    species: str | None = None, license: str | None = None, attribution: str | None = None,
                    frame: str | dict | None = None) -> Muscle:
    """The linked solids as a muscle document (format 1.1: ``links``)."""
    notes = (f"Reconstructed by myosolid {__version__} from axial contours every "
             f"{rec.report['parameters']['spacing_mm']:g} mm along {rec.report['parameters']['axis']}: a trunk and "
             f"{len(rec.parts) - 1} branches joined at common points (links).")
    return contour_muscle(rec.records(), source_path=source_path, name=name, notes=notes, origin=rec.origin,
                          side=side, species=species, license=license, attribution=attribution, frame=frame,
                          links=rec.links)
