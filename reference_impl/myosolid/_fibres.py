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

import numpy as np

from ._errors import ParameterError, ShapeError
from ._solid import BSplineSolid
from ._typing import ArrayLike, FloatArray

__all__ = ["seed_fibres", "fibre_polylines", "fibre_direction", "architecture", "SOLEUS_REFERENCES"]

SOLEUS_REFERENCES = {
    "Bolsterlee2018": "Bolsterlee B, Finni T, D'Souza A, Eguchi J, Clarke EC, Herbert RD. Three-dimensional "
                      "architecture of the whole human soleus muscle in vivo. PeerJ 6:e4610 (2018).",
    "Agur2003": "Agur AM, Ng-Thow-Hing V, Ball KA, Fiume E, McKee NH. Documentation and three-dimensional modelling "
                "of human soleus muscle architecture. Clin Anat 16:285-293 (2003).",
    "Ward2009": "Ward SR, Eng CM, Smallwood LH, Lieber RL. Are current measurements of lower extremity muscle "
                "architecture accurate? Clin Orthop Relat Res 467:1074-1082 (2009).",
}


def _face_grid(solid: BSplineSolid, w: float, n: int = 48):
    """Cells of the face w on a uniform (u, v) grid: centres, corner params and exact areas (mm^2)."""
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


def _face_centroid_area(solid: BSplineSolid, w: float):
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


def _stats(x: FloatArray) -> dict:
    return {"mean": float(np.mean(x)), "sd": float(np.std(x, ddof=1)) if len(x) > 1 else 0.0,
            "p5": float(np.percentile(x, 5)), "median": float(np.median(x)), "p95": float(np.percentile(x, 95))}


def _line_between_faces(solids: list[BSplineSolid]) -> np.ndarray:
    """Unit line from the area centroid of the solids' origin faces to that of their insertion faces."""
    o = np.zeros(3)
    i = np.zeros(3)
    ao = ai = 0.0
    for s in solids:
        c0, a0 = _face_centroid_area(s, 0.0)
        c1, a1 = _face_centroid_area(s, 1.0)
        o, i, ao, ai = o + c0 * a0, i + c1 * a1, ao + a0, ai + a1
    line = i / ai - o / ao
    return line / np.linalg.norm(line)


def _architecture_of(solids: list[BSplineSolid], n_fibres: int, seed: int, line: np.ndarray | None = None) -> dict:
    areas = [_face_centroid_area(s, 0.0)[1] for s in solids]
    total = sum(areas)
    counts = [max(1, int(round(n_fibres * a / total))) for a in areas]
    lengths, pen, ao, ai = [], [], [], []
    a_origin = sum(areas)
    if line is None:
        line = _line_between_faces(solids)
    for i, (s, k) in enumerate(zip(solids, counts)):
        uv = seed_fibres(s, k, seed=seed + i)
        m = _fibre_measures(s, uv)
        lengths.append(m["length"])
        pen.append(np.degrees(np.arccos(np.clip(m["direction"] @ line, -1.0, 1.0))))
        ao.append(m["attach_origin"])
        ai.append(m["attach_insertion"])
    lengths, pen = np.concatenate(lengths), np.concatenate(pen)
    volume = float(sum(s.volume() for s in solids))
    lf = float(lengths.mean())
    theta = float(np.radians(pen.mean()))
    return {
        "volume_mm3": volume,
        "fibres": int(len(lengths)),
        "fibre_length_mm": _stats(lengths),
        "pennation_line_of_action_deg": _stats(pen),
        "attachment_angle_deg": {"origin": _stats(np.concatenate(ao)), "insertion": _stats(np.concatenate(ai))},
        "pcsa_mm2": {"volume_over_length": volume / lf, "with_pennation": float(volume * np.cos(theta) / lf)},
        "line_of_action": line.tolist(),
        "origin_area_mm2": float(a_origin),
        "sampling_density_per_mm2": float(len(lengths) / a_origin),
    }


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
    """
    defs = {"pennation_line_of_action_deg": "angle between a fibre's chord (origin end to insertion end) and "
                                            "the line from the origin face's area centroid to the insertion face's "
                                            "(for a nested solid: the faces of the muscle it sits in)",
            "attachment_angle_deg": "angle between the fibre at its end and the tangent plane of the attachment "
                                    "face (w = 0 origin, w = 1 insertion) there; after Agur et al. 2003",
            "pcsa_mm2": "volume / mean fibre length, and volume cos(mean pennation) / mean fibre length",
            "fibres": "seeded uniformly by area on the origin face; lengths by Gauss quadrature along w"}
    if isinstance(solid_or_muscle, BSplineSolid):
        out = _architecture_of([solid_or_muscle], n_fibres, seed)
        out["definitions"] = defs
        return out
    muscle = solid_or_muscle
    out = {"solids": {}, "groups": {}, "definitions": defs}
    for i, rec in enumerate(muscle.solids.values()):
        out["solids"][rec.id] = _architecture_of([rec.solid], n_fibres, seed + 1000 * i)
        out["solids"][rec.id]["fibre_group"] = rec.fibre_group
    parent = {n.child: n.parent for n in muscle.nesting}

    def root(i):
        while i in parent:
            i = parent[i]
        return i

    for group, ids in muscle.fibre_groups().items():
        # nested solids (compartments) are pennate against the line of action of the muscle they sit in
        roots = {root(i) for i in ids}
        line = None
        if len(roots) == 1 and next(iter(roots)) not in ids:
            line = _line_between_faces([muscle.solids[next(iter(roots))].solid])
        out["groups"][group] = _architecture_of([muscle.solids[i].solid for i in ids], n_fibres, seed, line)
        if line is not None:
            out["groups"][group]["line_of_action_of"] = next(iter(roots))
    for sid in out["solids"]:
        r = root(sid)
        if r != sid:
            a = _architecture_of([muscle.solids[sid].solid], n_fibres, seed,
                                 _line_between_faces([muscle.solids[r].solid]))
            out["solids"][sid]["pennation_line_of_action_deg"] = a["pennation_line_of_action_deg"]
            out["solids"][sid]["pcsa_mm2"] = a["pcsa_mm2"]
            out["solids"][sid]["line_of_action"] = a["line_of_action"]
            out["solids"][sid]["line_of_action_of"] = r
    return out
