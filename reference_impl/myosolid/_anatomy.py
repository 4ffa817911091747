"""Anatomical checks of a muscle document: orientation, compartments that partition, architecture reports.

These rules need the fibre and nesting stages, which come after the validator
in the pipeline, so they plug into it through its one extension point,
:func:`myosolid._validate.register_document_check`, when the package is
imported. Each check takes the parsed document, the solids the validator
built (id to :class:`BSplineSolid`) and the validator's issue collector, and
adds issues with their codes; none raises on a document.

* **Origin sense** (``ORIGIN_SENSE``): with ``muscle.origin`` and a frame whose
  axes name superior or inferior, the origin face (``w = 0``) of every root
  solid with fibres lies on the declared side of its insertion face
  (area centroids, along the superior axis).
* **Fibres against the parent** (``FIBRES_AGAINST_PARENT``): a nested solid's
  mean fibre chord runs within 90 degrees of its root's line of action.
* **Compartments** (``COMPARTMENTS_VOLUME``, ``COMPARTMENTS_GAP``,
  ``COMPARTMENTS_OVERLAP``): the fibre-carrying children of a solid whose group is
  ``whole``, when they carry two or more fibre groups, partition it: exact volumes summing to the parent's within 1 %,
  sampled coverage at least 98 % and overlap at most 0.5 % (judged on the
  99 % confidence bound of the sample).
* **Architecture reports** (``ARCHITECTURE_INVALID``, ``ARCHITECTURE_MISMATCH``):
  a stored ``architecture_report`` has pennation in [0, 90) degrees and PCSA
  > 0, and agrees with the report recomputed from its ``method`` (fibre count
  and seed) within :data:`ARCHITECTURE_TOLERANCE`.
"""

from __future__ import annotations

import math
from typing import TypedDict

import numpy as np

from ._fibres import face_centroid_area, group_architecture, line_of_action, root_of, seed_fibres
from ._frames import frame_direction
from ._validate import register_document_check

__all__ = ["ARCHITECTURE_TOLERANCE", "PARTITION_LIMITS", "check_document"]

ARCHITECTURE_TOLERANCE = {"relative": 1e-6, "absolute": 1e-9}


class _PartitionLimits(TypedDict):
    """How well compartments must partition their parent, and the sampling that measures it."""

    coverage_min: float
    overlap_max: float
    volume_sum_relative: float
    points: int
    seed: int


PARTITION_LIMITS: _PartitionLimits = {"coverage_min": 0.98, "overlap_max": 0.005, "volume_sum_relative": 0.01,
                                       "points": 400, "seed": 0}
MAX_REPORT_FIBRES = 20000
_COMPARED = (("volume_mm3",), ("fibre_length_mm", "mean"), ("pennation_line_of_action_deg", "mean"),
             ("attachment_angle_deg", "origin", "mean"), ("pcsa_mm2", "with_pennation"),
             ("pcsa_mm2", "volume_over_length"))


def _has_fibres(s: dict) -> bool:
    return isinstance(s.get("fibres"), dict)


def _wilson(k: int, n: int, z: float = 2.576) -> tuple[float, float]:
    """The 99 % Wilson interval of a proportion k / n."""
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return c - h, c + h


def _check_origin(doc, index, solids, parent_of, col) -> None:
    origin = (doc.get("muscle") or {}).get("origin")
    sup = frame_direction(doc.get("frame"), "superior")
    if origin is None or sup is None:
        return
    for sid, solid in solids.items():
        if sid in parent_of or not _has_fibres(doc["solids"][index[sid]]):
            continue
        # > 0: origin superior
        rise = float((face_centroid_area(solid, 0.0)[0] - face_centroid_area(solid, 1.0)[0]) @ sup)
        if (rise <= 0) if origin == "proximal" else (rise >= 0):
            col.add("ORIGIN_SENSE", f"/solids/{index[sid]}/knots/w", id=sid, distance=abs(rise),
                    where="below" if rise < 0 else "above", origin=origin)


def _check_fibre_sense(doc, index, solids, roots, col) -> None:
    lines = {}
    for sid, root in roots.items():
        if root == sid or root not in solids or not _has_fibres(doc["solids"][index[sid]]):
            continue
        if root not in lines:
            lines[root] = line_of_action([solids[root]])
        s = solids[sid]
        uv = seed_fibres(s, 64, seed=0)
        n = len(uv)
        ends = s.evaluate(np.column_stack([np.repeat(uv, 2, axis=0), np.tile([0.0, 1.0], n)])).reshape(n, 2, 3)
        chord = ends[:, 1] - ends[:, 0]
        mean = chord.sum(axis=0)
        cosang = float(mean @ lines[root] / (np.linalg.norm(mean) or 1.0))
        if cosang < 0:
            col.add("FIBRES_AGAINST_PARENT", f"/solids/{index[sid]}/fibres", id=sid, parent=root,
                    angle=math.degrees(math.acos(max(-1.0, min(1.0, cosang)))))


def _check_partition(doc, index, solids, parent_of, col) -> None:
    children: dict = {}
    for child, (parent, _) in parent_of.items():
        if child in solids and parent in solids and _has_fibres(doc["solids"][index[child]]):
            children.setdefault(parent, []).append(child)
    for parent, kids in children.items():
        if ((doc["solids"][index[parent]].get("fibres") or {}).get("group")) != "whole":
            continue
        groups = {(doc["solids"][index[k]].get("fibres") or {}).get("group") for k in kids}
        if len(groups - {None}) < 2:  # one nested solid is no compartmentalisation
            continue
        ptr = f"/solids/{index[parent]}"
        p = solids[parent]
        total = p.volume()
        vsum = sum(solids[k].volume() for k in kids)
        if abs(vsum / total - 1.0) > PARTITION_LIMITS["volume_sum_relative"]:
            col.add("COMPARTMENTS_VOLUME", ptr, id=parent, ratio=vsum / total, count=len(kids))
        n = PARTITION_LIMITS["points"]
        rng = np.random.default_rng(PARTITION_LIMITS["seed"])
        cand = rng.random((8 * n, 3))
        J = p.jacobian(cand)
        det = np.einsum("nd,nd->n", J[:, :, 0], np.cross(J[:, :, 1], J[:, :, 2]))
        keep = cand[rng.random(len(cand)) * det.max() < det][:n]  # uniform by volume (det J rejection)
        x = p.evaluate(keep)
        hits = np.zeros(len(x), dtype=np.int64)
        for k in kids:
            hits += solids[k].invert(x)[1]
        m = len(x)
        covered, doubled = int(np.sum(hits >= 1)), int(np.sum(hits >= 2))
        if _wilson(covered, m)[1] < PARTITION_LIMITS["coverage_min"]:
            col.add("COMPARTMENTS_GAP", ptr, id=parent, coverage=covered / m, points=m,
                    need=PARTITION_LIMITS["coverage_min"])
        if _wilson(doubled, m)[0] > PARTITION_LIMITS["overlap_max"]:
            col.add("COMPARTMENTS_OVERLAP", ptr, id=parent, overlap=doubled / m, points=m,
                    limit=PARTITION_LIMITS["overlap_max"])


def _get(d, path):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d if isinstance(d, (int, float)) and not isinstance(d, bool) else None


def _check_architecture(doc, index, solids, parent_of, col) -> None:
    for sid, i in index.items():
        rep = doc["solids"][i].get("architecture_report")
        if not isinstance(rep, dict) or sid not in solids:
            continue
        ptr = f"/solids/{index[sid]}/architecture_report"
        pen = _get(rep, ("pennation_line_of_action_deg", "mean"))
        bad = []
        if pen is not None and not 0.0 <= pen < 90.0:
            bad.append(f"mean pennation {pen:.3g} deg is outside [0, 90)")
        for key in ("with_pennation", "volume_over_length"):
            v = _get(rep, ("pcsa_mm2", key))
            if v is not None and v <= 0:
                bad.append(f"PCSA ({key}) {v:.4g} mm^2 is not positive")
        n_f, seed = _get(rep, ("method", "n_fibres")), _get(rep, ("method", "seed"))
        if n_f is None or seed is None or int(n_f) != n_f or not 1 <= n_f <= MAX_REPORT_FIBRES or int(seed) != seed:
            bad.append(f"method.n_fibres (1 to {MAX_REPORT_FIBRES}) and method.seed (an integer) are needed to "
                       "recompute it")
        for b in bad:
            col.add("ARCHITECTURE_INVALID", ptr, id=sid, reason=b)
        if any("method" in b for b in bad):
            continue
        root = root_of(sid, {c: p for c, (p, _) in parent_of.items()})
        line = line_of_action([solids[root]]) if root != sid and root in solids else None
        fresh = group_architecture([solids[sid]], int(n_f), int(seed), line)
        for path in _COMPARED:
            want, got = _get(fresh, path), _get(rep, path)
            if got is None or want is None:
                continue
            if abs(got - want) > ARCHITECTURE_TOLERANCE["relative"] * abs(want) + ARCHITECTURE_TOLERANCE["absolute"]:
                col.add("ARCHITECTURE_MISMATCH", f"{ptr}/{'/'.join(path)}", id=sid, field=".".join(path),
                        stored=got, computed=want)


def check_document(doc: dict, solids: dict, col) -> None:
    """Run the anatomical checks on a document whose solids the validator built (see the module notes)."""
    index = {s["id"]: i for i, s in enumerate(doc.get("solids", [])) if isinstance(s, dict) and "id" in s}
    parent_of: dict[str, tuple[str, int]] = {}
    for i, n in enumerate(doc.get("nesting") or []):
        parent_of.setdefault(n["child"], (n["parent"], i))
    roots = {sid: root_of(sid, {c: p for c, (p, _) in parent_of.items()}) for sid in solids}
    _check_origin(doc, index, solids, parent_of, col)
    _check_fibre_sense(doc, index, solids, roots, col)
    _check_partition(doc, index, solids, parent_of, col)
    _check_architecture(doc, index, solids, parent_of, col)


register_document_check(check_document)
