"""Fibres and architecture: streamlines along w, and the numbers simulators need.

A fibre is the iso-curve along w at fixed (u, v), from the origin (w = 0) to
the insertion (w = 1); the fibre direction at a point is the unit dV/dw there.
:func:`architecture` measures, per solid and per fibre group: volume, fibre
length, pennation and PCSA, over fibres seeded uniformly by area on the w = 0
face.

Pennation is reported two ways:

* ``pennation_line_of_action_deg``: the angle between the fibre's chord (origin
  end to insertion end) and the line of action, the line from the area centroid of the
  origin face (w = 0) to that of the insertion face (w = 1);
* ``attachment_angle_deg``: after Agur et al. 2003, the angle between the fibre
  at each end and the tangent plane of the attachment surface there (90 degrees
  for a fibre perpendicular to its aponeurosis), at the origin and the insertion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._errors import ParameterError, ShapeError
from ._nesting import invert, invert_on_face, may_contain
from ._solid import BSplineSolid
from ._typing import ArrayLike, FloatArray

__all__ = ["seed_fibres", "fibre_polylines", "fibre_direction", "architecture", "group_architecture", "line_of_action",
           "SOLEUS_REFERENCES", "ARCHITECTURE_DEFINITIONS", "solid_architectures", "architecture_rows",
           "architecture_markdown", "face_centroid_area", "root_of", "fibre_field", "FibreField",
           "fibre_solid_order", "distribution"]

JOIN_SNAP = 0.05    # a fibre this close to a joined cap (times the sqrt of the cap's area it leaves) goes on in it

SOLEUS_REFERENCES = {
    "Bolsterlee2018": "Bolsterlee B, Finni T, D'Souza A, Eguchi J, Clarke EC, Herbert RD. Three-dimensional "
                      "architecture of the whole human soleus muscle in vivo. PeerJ 6:e4610 (2018).",
    "Agur2003": "Agur AM, Ng-Thow-Hing V, Ball KA, Fiume E, McKee NH. Documentation and three-dimensional modelling "
                "of human soleus muscle architecture. Clin Anat 16:285-293 (2003).",
    "Ward2009": "Ward SR, Eng CM, Smallwood LH, Lieber RL. Are current measurements of lower extremity muscle "
                "architecture accurate? Clin Orthop Relat Res 467:1074-1082 (2009).",
}


def _face_grid(solid: BSplineSolid, w: float, n: int = 48):
    """Cells of the face w on a uniform (u, v) grid: centres, corner params and areas (mm^2) by the midpoint
    rule (|dV/du x dV/dv| at the centre times the cell's parameter area)."""
    u = (np.arange(n) + 0.5) / n
    v = (np.arange(2 * n) + 0.5) / (2 * n)
    g = np.stack(np.meshgrid(u, v, indexing="ij"), -1).reshape(-1, 2)
    params = np.column_stack([g, np.full(len(g), float(w))])
    J = solid.jacobian(params)
    da = np.linalg.norm(np.cross(J[:, :, 0], J[:, :, 1]), axis=1) / (n * 2 * n)
    return params, da, (1.0 / n, 1.0 / (2 * n))


def seed_fibres(solid: BSplineSolid, n: int = 2000, *, seed: int = 0) -> FloatArray:
    """(u, v) of ``n`` fibre seeds uniform by area on the origin face (w = 0), shape (n, 2)."""
    n = int(n)
    if n < 1:
        raise ParameterError(f"n: got {n}; need at least 1 fibre")
    params, da, (hu, hv) = _face_grid(solid, 0.0)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(da), size=n, p=da / da.sum())
    jitter = (rng.random((n, 2)) - 0.5) * [hu, hv]
    uv = params[pick, :2] + jitter
    uv[:, 0] = np.clip(uv[:, 0], 0.0, 1.0)
    uv[:, 1] %= 1.0
    return uv


def fibre_polylines(solid: BSplineSolid, seeds: ArrayLike, n_points: int = 33) -> FloatArray:
    """Fibres through seeds (u, v) as polylines from origin to insertion, shape (M, n_points, 3)."""
    uv = np.asarray(seeds, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ShapeError(f"seeds: got shape {uv.shape}; need (M, 2) parameters (u, v)")
    w = np.linspace(0.0, 1.0, int(n_points))
    p = np.concatenate([np.repeat(uv, len(w), axis=0), np.tile(w, len(uv))[:, None]], axis=1)
    return solid.evaluate(p).reshape(len(uv), len(w), 3)


def fibre_direction(solid: BSplineSolid, points: ArrayLike) -> tuple[FloatArray, np.ndarray]:
    """Unit fibre direction (dV/dw) at points inside the solid (through inversion); and the inside flags."""
    params, ok = solid.invert(points)
    d = solid.jacobian(params)[:, :, 2]
    return d / np.linalg.norm(d, axis=1, keepdims=True), ok


@dataclass
class FibreField:
    """The fibre field at points: what :func:`fibre_field` returns.

    Attributes
    ----------
    direction : ndarray, shape (N, 3)
        Unit fibre direction (dV/dw of the owning solid: origin to insertion); NaN where no solid holds the point.
    cross : ndarray, shape (N, 3)
        Unit cross-fibre direction (dV/du made orthogonal to the fibre); NaN likewise.
    solid : ndarray of int, shape (N,)
        Index into ``solids`` of the innermost fibre-carrying solid holding each point; -1 for none.
    solids : list of str
        The fibre-carrying solids in the order they were tried.
    params : ndarray, shape (N, 3)
        (u, v, w) of each point in its owning solid (NaN for none).
    distance : ndarray, shape (N,)
        0 for a point inside its solid; for a point reached (``reach_mm``), its distance to that solid (mm);
        NaN for none.

    Properties: ``inside`` (held by its solid: distance 0), ``defined`` (a direction is given: inside, or
    reached); ``ids()`` gives the owning solid's id per point (None where undefined).
    """

    direction: FloatArray
    cross: FloatArray
    solid: np.ndarray
    solids: list
    params: FloatArray
    distance: FloatArray

    @property
    def inside(self) -> np.ndarray:
        """True where some fibre-carrying solid holds the point."""
        return self.distance == 0.0

    @property
    def defined(self) -> np.ndarray:
        """True where the field gives a direction (inside a solid, or within the reach of one)."""
        return self.solid >= 0

    def ids(self) -> list:
        """The owning solid's id per point (None for none)."""
        return [self.solids[i] if i >= 0 else None for i in self.solid]


def _depths(muscle) -> dict:
    parent = {link.child: link.parent for link in muscle.nesting}
    out = {}
    for sid in muscle.solids:
        d, cur, seen = 0, sid, {sid}
        while cur in parent and parent[cur] not in seen:
            cur = parent[cur]
            seen.add(cur)
            d += 1
        out[sid] = d
    return out


def fibre_solid_order(muscle, solids=None) -> list:
    """Fibre-carrying solids in the order the field tries them: deepest nesting first (a compartment inside a
    compartment wins), then larger volume first (so the most points are claimed early)."""
    depth = _depths(muscle)
    if solids is not None:
        unknown = [i for i in solids if i not in muscle.solids]
        if unknown:
            raise ParameterError(f"solids: no solid {unknown[0]!r}; the document has {', '.join(muscle.solids)}")
        bare = [i for i in solids if not muscle.solids[i].fibre_group]
        if bare:
            raise ParameterError(f"solids: {bare[0]!r} has no fibre group, so no fibre direction; the fibre-carrying "
                                 f"solids are {', '.join(i for i in muscle.solids if muscle.solids[i].fibre_group)}")
    ids = [i for i in (solids if solids is not None else muscle.solids) if muscle.solids[i].fibre_group]
    return sorted(ids, key=lambda i: (-depth[i], -muscle.solids[i].solid.volume()))


def fibre_field(muscle, points: ArrayLike, *, solids=None, reach_mm: float = 10.0, candidates: int = 8,
                max_iter: int = 60) -> FibreField:
    """The fibre direction at points, from the innermost fibre-carrying solid that holds each.

    Parameters
    ----------
    muscle : Muscle
    points : array_like, shape (N, 3), mm
    solids : sequence of str, optional
        The solids to consider (default: every solid with a fibre group).
    reach_mm : float
        A point inside a muscle (a root solid) but in none of its nested fibre-carrying solids, within this
        distance of one, takes that solid's direction at its nearest point (``distance`` says how far), before
        the root itself (if it carries fibres) does: the fibre-aligned solids' field reaches the muscle's rim,
        beyond the outermost tracts. 0 gives directions of containing solids only; ``inf`` the nearest
        nested solid however far (what volumetric exports use where the muscle carries no fibres of its own).
    candidates, max_iter : int
        Inversion starts and Newton steps (see :func:`invert`).

    Returns
    -------
    FibreField
        Unit direction (origin to insertion), cross-fibre direction, the owning solid and its (u, v, w).
        One rule for the whole library: exports (per-element fibres) and architecture use it.
    """
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ShapeError(f"points: got shape {x.shape}; need (N, 3)")
    if not np.all(np.isfinite(x)):
        raise ShapeError("points: need finite coordinates")
    reach_mm = float(reach_mm)
    if not reach_mm >= 0:
        raise ParameterError(f"reach_mm: got {reach_mm}; need a distance >= 0 (inf: the nearest solid, however far)")
    order = fibre_solid_order(muscle, solids)
    depth = _depths(muscle)
    n = len(x)
    owner = np.full(n, -1)
    fib = np.full((n, 3), np.nan)
    cross = np.full((n, 3), np.nan)
    params = np.full((n, 3), np.nan)
    dist = np.full(n, np.nan)

    def claim(k, rows, p, d):
        J = muscle.solids[order[k]].solid.jacobian(p)
        f = J[:, :, 2] / np.linalg.norm(J[:, :, 2], axis=1, keepdims=True)
        c = J[:, :, 0] - np.einsum("nd,nd->n", J[:, :, 0], f)[:, None] * f
        c /= np.linalg.norm(c, axis=1, keepdims=True)
        owner[rows], fib[rows], cross[rows], params[rows], dist[rows] = k, f, c, p, d

    def contain(ks):
        for k in ks:
            todo = np.flatnonzero(owner < 0)
            if not todo.size:
                return
            solid = muscle.solids[order[k]].solid
            todo = todo[may_contain(solid, x[todo])]   # outside every span's box: outside the solid
            if not todo.size:
                continue
            p, ok = invert(solid, x[todo], candidates=candidates, max_iter=max_iter)
            if ok.any():
                claim(k, todo[ok], p[ok], 0.0)

    nested = [k for k, sid in enumerate(order) if depth[sid] > 0]
    contain(nested)
    if reach_mm > 0 and nested:   # near a nested fibre solid, inside its muscle: its direction at the nearest point
        parent = {link.child: link.parent for link in muscle.nesting}
        roots: dict = {}
        for k in nested:
            roots.setdefault(root_of(order[k], parent), []).append(k)
        best = np.full(n, np.inf)
        for root, ks in roots.items():
            todo = np.flatnonzero(owner < 0)
            if not todo.size:
                break
            _, in_root = invert(muscle.solids[root].solid, x[todo], candidates=candidates, max_iter=max_iter)
            todo = todo[in_root]      # the field reaches the muscle's rim, never outside the muscle
            for k in ks:
                if not todo.size:
                    break
                solid = muscle.solids[order[k]].solid
                p, _ = invert(solid, x[todo], candidates=candidates, max_iter=max_iter)
                for a, b in enumerate(solid.bases):   # the nearest point of the domain the iteration reached
                    p[:, a] = p[:, a] % 1.0 if b.periodic else np.clip(p[:, a], 0.0, 1.0)
                d = np.linalg.norm(solid.evaluate(p) - x[todo], axis=1)
                take = (d <= reach_mm) & (d < best[todo])
                if take.any():
                    claim(k, todo[take], p[take], d[take])
                    best[todo[take]] = d[take]   # a nearer solid tried later takes the point over
    contain([k for k in range(len(order)) if k not in nested])
    return FibreField(fib, cross, owner, order, params, dist)


def face_centroid_area(solid: BSplineSolid, w: float):
    """Area centroid (mm) and area (mm^2) of the face w = 0 or 1."""
    params, da, _ = _face_grid(solid, w)
    pts = solid.evaluate(params)
    return (pts * da[:, None]).sum(axis=0) / da.sum(), da.sum()


def _fibre_measures(solid: BSplineSolid, uv: FloatArray, *, points_per_span: int = 8) -> dict:
    """Per-fibre length (exact Gauss quadrature per span), mean tangent, end tangents and end face normals."""
    bw = solid.bases[2]
    x, wts, _, _ = bw.gauss_table(points_per_span)
    m = len(uv)
    p = np.concatenate([np.repeat(uv, len(x), axis=0), np.tile(x, m)[:, None]], axis=1)
    J = solid.jacobian(p).reshape(m, len(x), 3, 3)
    dw = J[..., 2]
    speed = np.linalg.norm(dw, axis=2)
    length = speed @ wts
    mean_dir = np.einsum("mqd,q->md", dw, wts)  # = end - start: the fibre's chord
    mean_dir /= np.linalg.norm(mean_dir, axis=1, keepdims=True)
    ends = {}
    for name, w in (("origin", 0.0), ("insertion", 1.0)):
        pe = np.column_stack([uv, np.full(m, w)])
        Je = solid.jacobian(pe)
        t = Je[:, :, 2] / np.linalg.norm(Je[:, :, 2], axis=1, keepdims=True)
        nrm = np.cross(Je[:, :, 0], Je[:, :, 1])
        size = np.linalg.norm(nrm, axis=1)
        bad = size <= 1e-12 * (np.linalg.norm(Je[:, :, 0], axis=1) ** 2 + 1e-300)
        if np.any(bad):  # on the axis: the face normal is the limit, from a point just off it
            pb = pe[bad].copy()
            pb[:, 0] = 1e-6
            Jb = solid.jacobian(pb)
            nrm[bad] = np.cross(Jb[:, :, 0], Jb[:, :, 1])
            size = np.linalg.norm(nrm, axis=1)
        nrm /= size[:, None]
        ends[name] = np.degrees(np.arcsin(np.clip(np.abs(np.einsum("md,md->m", t, nrm)), 0.0, 1.0)))
    return {"length": length, "direction": mean_dir, "attach_origin": ends["origin"],
            "attach_insertion": ends["insertion"]}


def distribution(x: FloatArray) -> dict:
    """mean, sd, p5, median and p95 of a sample: every distribution the architecture reports print."""
    return {"mean": float(np.mean(x)), "sd": float(np.std(x, ddof=1)) if len(x) > 1 else 0.0,
            "p5": float(np.percentile(x, 5)), "median": float(np.median(x)), "p95": float(np.percentile(x, 95))}


def line_of_action(solids: list[BSplineSolid]) -> np.ndarray:
    """Unit line from the area centroid of the solids' origin faces to that of their insertion faces."""
    o = np.zeros(3)
    i = np.zeros(3)
    ao = ai = 0.0
    for s in solids:
        c0, a0 = face_centroid_area(s, 0.0)
        c1, a1 = face_centroid_area(s, 1.0)
        o, i, ao, ai = o + c0 * a0, i + c1 * a1, ao + a0, ai + a1
    line = i / ai - o / ao
    return line / np.linalg.norm(line)


def group_architecture(solids: list[BSplineSolid], n_fibres: int, seed: int, line: np.ndarray | None = None) -> dict:
    """Architecture of solids taken together (one fibre group): fibres shared among them by origin-face area.

    ``line`` is the unit line of action to measure pennation against (default:
    the solids' own, :func:`line_of_action`). Pennation is the angle between
    the fibre's chord and the line of action as lines, so it lies in [0, 90]
    degrees whatever the fibre's sense; PCSA uses the cosine of the mean
    pennation and is positive.
    """
    areas = [face_centroid_area(s, 0.0)[1] for s in solids]
    total = sum(areas)
    counts = [max(1, int(round(n_fibres * a / total))) for a in areas]
    length_parts: list[np.ndarray] = []
    pen_parts: list[np.ndarray] = []
    ao: list[np.ndarray] = []
    ai: list[np.ndarray] = []
    a_origin = sum(areas)
    if line is None:
        line = line_of_action(solids)
    for i, (s, k) in enumerate(zip(solids, counts, strict=True)):
        uv = seed_fibres(s, k, seed=seed + i)
        m = _fibre_measures(s, uv)
        length_parts.append(m["length"])
        pen_parts.append(np.degrees(np.arccos(np.clip(np.abs(m["direction"] @ line), 0.0, 1.0))))
        ao.append(m["attach_origin"])
        ai.append(m["attach_insertion"])
    return _measures(solids, np.concatenate(length_parts), np.concatenate(pen_parts), ao, ai, line, a_origin,
                     n_fibres, seed)


def _measures(solids, lengths, pen, ao, ai, line, a_origin, n_fibres, seed) -> dict:
    """The architecture measures of fibres of solids taken together (every group's and linked parts')."""
    volume = float(sum(s.volume() for s in solids))
    lf = float(lengths.mean())
    theta = float(np.radians(pen.mean()))
    return {
        "volume_mm3": volume,
        "fibres": int(len(lengths)),
        "fibre_length_mm": distribution(lengths),
        "pennation_line_of_action_deg": distribution(pen),
        "attachment_angle_deg": {"origin": distribution(np.concatenate(ao)),
                                 "insertion": distribution(np.concatenate(ai))},
        "pcsa_mm2": {"volume_over_length": volume / lf, "with_pennation": float(volume * np.cos(theta) / lf)},
        "line_of_action": line.tolist(),
        "origin_area_mm2": float(a_origin),
        "sampling_density_per_mm2": float(len(lengths) / a_origin),
        "method": {"n_fibres": int(n_fibres), "seed": int(seed)},
    }


ARCHITECTURE_DEFINITIONS = {
    "pennation_line_of_action_deg": "angle between a fibre's chord (origin end to insertion end) and the line from "
                                    "the origin face's area centroid to the insertion face's, as lines: in [0, 90] "
                                    "(for a nested solid: the faces of the root solid it sits in)",
    "attachment_angle_deg": "angle between the fibre at its end and the tangent plane of the attachment face "
                            "(w = 0 origin, w = 1 insertion) there; after Agur et al. 2003",
    "pcsa_mm2": "volume / mean fibre length, and volume cos(mean pennation against the line of action) / mean "
                "fibre length",
    "fibres": "seeded uniformly by area on the origin face (method.n_fibres per solid, method.seed); lengths by "
              "Gauss quadrature along w",
}


def root_of(sid: str, parent: dict) -> str:
    """The solid a nesting chain ends at (child id to parent id), cycles cut."""
    seen = {sid}
    while sid in parent and parent[sid] not in seen:
        sid = parent[sid]
        seen.add(sid)
    return sid


def solid_architectures(solids: dict, parent: dict, *, n_fibres: int = 2000, seed: int = 0) -> dict:
    """Per-solid architecture of a set of solids with nesting: the numbers a document's ``architecture_report`` holds.

    Parameters
    ----------
    solids : dict of str to BSplineSolid, in document order
    parent : dict of str to str
        Child id to parent id (the nesting links).

    A nested solid's pennation is measured against the line of action of the
    root solid it sits in; solid number ``i`` (in order) is seeded with
    ``seed + 1000 i``.
    """
    out = {}
    lines: dict = {}
    for i, (sid, solid) in enumerate(solids.items()):
        root = root_of(sid, parent)
        line = None
        if root != sid and root in solids:
            if root not in lines:
                lines[root] = line_of_action([solids[root]])
            line = lines[root]
        a = group_architecture([solid], n_fibres, seed + 1000 * i, line)
        if line is not None:
            a["line_of_action_of"] = root
        out[sid] = a
    return out


def architecture(solid_or_muscle, *, n_fibres: int = 2000, seed: int = 0) -> dict:
    """Fibre architecture of a solid, or of every solid and fibre group of a muscle.

    Parameters
    ----------
    solid_or_muscle : BSplineSolid or Muscle
    n_fibres : int
        Fibres per solid (per group: shared among its solids by origin-face area); at least 1,000
        recommended.

    Returns
    -------
    dict
        For a solid: its measures (see the module notes). For a muscle:
        ``{"solids": {id: measures}, "groups": {group: measures}, "definitions": ...}``.
        Pennation lies in [0, 90] degrees and PCSA is positive by construction.
    """
    if isinstance(solid_or_muscle, BSplineSolid):
        out = group_architecture([solid_or_muscle], n_fibres, seed)
        out["definitions"] = dict(ARCHITECTURE_DEFINITIONS)
        return out
    muscle = solid_or_muscle
    parent = {n.child: n.parent for n in muscle.nesting}
    per_solid = solid_architectures({sid: rec.solid for sid, rec in muscle.solids.items()}, parent,
                                    n_fibres=n_fibres, seed=seed)
    out = {"solids": {}, "groups": {}, "definitions": dict(ARCHITECTURE_DEFINITIONS)}
    for sid, rec in muscle.solids.items():
        if rec.fibre_group:   # a solid without fibres (a muscle whose fibres are in fibre-aligned solids) has none
            out["solids"][sid] = {**per_solid[sid], "fibre_group": rec.fibre_group}
    chains = _linked_chains(muscle)
    for group, ids in muscle.fibre_groups().items():
        # (a ring of links with no free origin face has nowhere to start: each part is measured alone)
        chain = next((c for c in chains if set(c[0]) == set(ids) and c[1]), None)
        if chain is not None:   # linked parts (a branched muscle): fibres run through the joins
            out["groups"][group] = linked_architecture(muscle, chain, n_fibres, seed)
            continue
        # nested solids (compartments) are pennate against the line of action of the muscle they sit in
        roots = {root_of(i, parent) for i in ids}
        line = None
        if len(roots) == 1 and next(iter(roots)) not in ids:
            line = line_of_action([muscle.solids[next(iter(roots))].solid])
        out["groups"][group] = group_architecture([muscle.solids[i].solid for i in ids], n_fibres, seed, line)
        if line is not None:
            out["groups"][group]["line_of_action_of"] = next(iter(roots))
    return out


def _linked_chains(muscle) -> list[tuple[list[str], list[str], dict[str, list[str]]]]:
    """Linked parts joined cap to cap (a branched muscle), one entry per connected set: ``(all ids, first
    parts, next parts)``. The fibres start in a first part (its w = 0 face free) and go on through each
    part's w = 1 cap into the parts joined there at their w = 0 (``next parts``, empty where w = 1 is free)."""
    pairs = []
    for k in getattr(muscle, "links", []):
        wa, wb = np.asarray(k.a_parameters)[:, 2], np.asarray(k.b_parameters)[:, 2]
        if not (np.all(wa == wa[0]) and np.all(wb == wb[0]) and {wa[0], wb[0]} == {0.0, 1.0}):
            continue
        pairs.append((k.a, k.b) if wa[0] == 1.0 else (k.b, k.a))    # (joined at its w = 1, joined at its w = 0)
    order: list[str] = []
    owner: dict[str, str] = {}

    def root(x: str) -> str:
        while owner[x] != x:
            x = owner[x]
        return x

    for k in getattr(muscle, "links", []):
        for x in (k.a, k.b):
            if any(x in p for p in pairs) and x not in owner:
                owner[x] = x
                order.append(x)
    for x, y in pairs:
        owner[root(y)] = root(x)
    out = []
    for r in dict.fromkeys(root(x) for x in order):
        ids = [x for x in order if root(x) == r]
        nexts = {x: [y for y in ids if (x, y) in pairs] for x in ids}
        starts = [x for x in ids if not any(y == x for _, y in pairs)]
        out.append((ids, starts, nexts))
    return out


def linked_architecture(muscle, chain, n_fibres: int, seed: int) -> dict:
    """Architecture of linked parts, with fibres followed through the joins (see ``architecture``).

    Fibres are seeded by area on the free origin faces (w = 0 of the parts the fibres start in), followed
    along w to the joined cap, continued from the point reached along w of the part that holds it
    (found by inversion), and so on through every join to a free insertion face. Linked caps agree at their
    common points and may part by a fraction of a millimetre between them: a fibre reaching a cap just
    outside every part joined there goes on in the nearest, when within ``JOIN_SNAP`` times the square root
    of the cap's area (``fibres_moved_onto_a_joined_cap`` counts them); one farther from all of them ends
    there (``fibres_ending_at_the_join``).
    """
    ids, starts, nexts = chain
    solids = {i: muscle.solids[i].solid for i in ids}
    firsts = [solids[i] for i in starts]
    areas = [face_centroid_area(s, 0.0)[1] for s in firsts]
    counts = [max(1, int(round(n_fibres * a / sum(areas)))) for a in areas]
    lengths, chords, ao, ai = [], [], [], []
    stopped = snapped = 0
    for n, (s, k) in enumerate(zip(firsts, counts, strict=True)):
        uv = seed_fibres(s, k, seed=seed + n)
        m1 = _fibre_measures(s, uv)
        start = s.evaluate(np.column_stack([uv, np.zeros(len(uv))]))

        def walk(pid: str, mid, rows, acc, start=start, m1=m1, path: tuple = ()) -> int:
            """Fibres ``rows`` (of this start's seeds) at ``mid`` on ``pid``'s joined w = 1 cap, ``acc`` long so
            far: on through the parts joined there (never back into one on ``path``, as a ring of links would
            lead); returns how many end at the join."""
            nonlocal snapped

            def go(nid: str, sel, uv2) -> int:
                t = solids[nid]
                m2 = _fibre_measures(t, uv2)
                end = t.evaluate(np.column_stack([uv2, np.ones(len(uv2))]))
                if nexts[nid]:
                    return walk(nid, end, rows[sel], acc[sel] + m2["length"], path=(*path, pid))
                lengths.append(acc[sel] + m2["length"])
                chords.append(end - start[rows[sel]])
                ao.append(m1["attach_origin"][rows[sel]])
                ai.append(m2["attach_insertion"])
                return 0

            # each point on the joined cap into the face of each part joined there: the one holding it (at
            # rounding distance), else the nearest within JOIN_SNAP of the cap's size (the caps agree at the
            # common points and may part by a fraction of a millimetre between them)
            near = np.full(len(rows), np.inf)
            into = np.full(len(rows), -1)
            uvs = np.zeros((len(rows), 2))
            for n_id, nid in enumerate(nexts[pid]):
                if nid in path or nid == pid:
                    continue
                par = invert_on_face(solids[nid], mid, 0.0)
                d = np.linalg.norm(solids[nid].evaluate(par) - mid, axis=1)
                better = d < near
                near[better], into[better], uvs[better] = d[better], n_id, par[better, :2]
            bound = JOIN_SNAP * np.sqrt(face_centroid_area(solids[pid], 1.0)[1])
            done = near <= bound
            snapped += int(np.sum(done & (near > solids[pid].tolerances.inversion)))
            ended = 0
            for n_id, nid in enumerate(nexts[pid]):
                sel = np.flatnonzero(done & (into == n_id))
                if sel.size:
                    ended += go(nid, sel, uvs[sel])
            return ended + int((~done).sum())

        mid = s.evaluate(np.column_stack([uv, np.ones(len(uv))]))
        stopped += walk(starts[n], mid, np.arange(len(uv)), m1["length"])
    length = np.concatenate(lengths)
    chord = np.concatenate(chords)
    chord /= np.linalg.norm(chord, axis=1, keepdims=True)
    o_faces = [face_centroid_area(f, 0.0) for f in firsts]
    lasts = [solids[i] for i in ids if not nexts[i]]
    i_faces = [face_centroid_area(f, 1.0) for f in lasts]
    o = sum(c * a for c, a in o_faces) / sum(a for _, a in o_faces)
    i = sum(c * a for c, a in i_faces) / sum(a for _, a in i_faces)
    line = (i - o) / np.linalg.norm(i - o)
    pen = np.degrees(np.arccos(np.clip(np.abs(chord @ line), 0.0, 1.0)))
    out = _measures(list(solids.values()), length, pen, ao, ai, line, float(sum(areas)), n_fibres, seed)
    out["fibres_ending_at_the_join"] = stopped
    out["fibres_moved_onto_a_joined_cap"] = snapped
    out["linked"] = {"parts": list(ids), "fibres_start_in": list(starts),
                     "method": "fibres along w of the part they start in, continued through the join along w of "
                               "the part holding the point reached (inversion)"}
    return out


def architecture_rows(arch: dict, *, kind: str = "groups", keys=None) -> list[dict]:
    """The architecture table every report prints (the ``architecture`` command, catalogue READMEs).

    One row per solid or group (``kind``), in ``keys`` order (default: all):
    name, volume (cm^3), fibre length mean and SD (mm), pennation against the
    line of action (deg), attachment angle at the origin (deg), PCSA with
    pennation (cm^2), each already rounded as printed.
    """
    table = arch[kind]
    rows = []
    for key in (keys if keys is not None else table):
        a = table[key]
        rows.append({"name": key, "volume_cm3": f"{a['volume_mm3'] / 1000:.1f}",
                     "fibre_length_mm": f"{a['fibre_length_mm']['mean']:.1f} +/- {a['fibre_length_mm']['sd']:.1f}",
                     "pennation_deg": f"{a['pennation_line_of_action_deg']['mean']:.1f}",
                     "attachment_deg": f"{a['attachment_angle_deg']['origin']['mean']:.1f}",
                     "pcsa_cm2": f"{a['pcsa_mm2']['with_pennation'] / 100:.1f}"})
    return rows


ARCHITECTURE_COLUMNS = ("group", "volume (cm^3)", "fibre length (mm)", "pennation, line of action (deg)",
                        "attachment angle at origin (deg)", "PCSA (cm^2)")


def architecture_markdown(arch: dict, *, kind: str = "groups", keys=None) -> str:
    """:func:`architecture_rows` as a Markdown table."""
    head = "| " + " | ".join(ARCHITECTURE_COLUMNS) + " |\n|" + " --- |" * len(ARCHITECTURE_COLUMNS)
    body = ["| " + " | ".join(r.values()) + " |" for r in architecture_rows(arch, kind=kind, keys=keys)]
    return "\n".join([head, *body])
