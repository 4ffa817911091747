"""Modelled soleus compartments that partition the whole muscle: marginal, posterior, anterior and a septum.

No real compartment boundaries or fibre coordinates are available for the
Visible Human meshes, so the compartments and their fibre paths are modelled
(and say so in provenance), then calibrated against published architecture
(Bolsterlee et al. 2018: posterior compartments about 80 % of the volume,
pennation about 31 degrees with the posterior about 12 degrees above the
anterior; fascicle length about 37 mm is reported beside, not forced).

Every compartment is a solid defined in the whole muscle's ``(U, V, W)`` space
and nested in it (stored as sample parameters, so it follows every
deformation of the whole muscle). The regions tile the whole muscle's
parameter cube, so the compartments partition the muscle up to the fit of
their faces (measured: :func:`partition_measures`):

* the **median septum** (group ``aponeurosis``): the cylinder ``U <= u_septum``
  round the axis, all ``V`` and ``W``; its w runs along the muscle;
* the rest, ``U >= u_septum``, split around the axis into sectors of ``V``:
  the **anterior** compartment (two halves either side of the most anterior
  ``V``), a **marginal** strip on each side of it, and the **posterior**
  compartment round the back. Each sector is a box whose fibres run from the
  septum (``w = 0``, the origin side) out to the muscle's surface (``w = 1``),
  shifted distally along ``W`` by ``shift * 4 W (1 - W)`` (zero at the end caps,
  which the sectors share with the whole muscle): the shift sets the pennation.
  The anterior halves also converge on their shared central line (a bipennate
  arrangement around the septum).

Every compartment's lattice starts on the parent's own knot lines and degrees over its region (a
sector's few spans along its fibres halved once, since the shift bends the parent's knot lines across
them), so the septum is the parent's cylinder exactly and a sector follows the parent's
detail; where det J is not yet proven positive, only the spans found folded are halved again
(:func:`_fit_positive`). A solid fitted on a lattice of its own would not resolve a fine or untangled
parent and folds.

Each group's shift is set so that its mean attachment angle at the origin (the
fibre against the tangent plane of the septum, after Agur et al. 2003) is its
target; the anterior width so that the posterior compartments (posterior and
marginal) hold the target share of the muscle volume outside the septum. The
marginal strips' width and the septum's radius are modelling choices (no
published figure), stated in :class:`SoleusTargets`. Fascicle length then
follows from the muscle's thickness and the pennation: it is reported beside
the published figure, not calibrated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._basis import BSplineBasis
from ._document import NestingLink
from ._errors import ParameterError
from ._fibres import group_architecture, line_of_action
from ._fit import Fit
from ._frames import frame_direction
from ._solid import BSplineSolid

__all__ = ["SoleusTargets", "soleus_compartments", "Compartment", "partition_measures"]


@dataclass(frozen=True)
class SoleusTargets:
    """Published architecture to calibrate against, and the model's own choices.

    ``pennation_deg``, ``posterior_minus_anterior_deg`` and
    ``posterior_volume_share`` are from Bolsterlee et al. 2018 (PeerJ 6:e4610);
    ``fibre_length_mm`` (same source) is reported beside the result, not
    calibrated. ``marginal_width_v`` (each strip's share of the circumference)
    and ``septum_u`` (the septum's radius as a share of the muscle's) are
    modelling choices: no published figure gives them.
    """

    fibre_length_mm: float = 37.0
    fibre_length_sd_mm: float = 8.0
    pennation_deg: float = 31.0
    pennation_sd_deg: float = 3.0
    posterior_minus_anterior_deg: float = 12.0
    posterior_volume_share: float = 0.80
    posterior_volume_share_sd: float = 0.05
    marginal_width_v: float = 0.03
    septum_u: float = 0.1

    def angles(self) -> dict:
        """Per-group attachment-angle targets: volume-weighted mean as published, posterior - anterior as published."""
        share = self.posterior_volume_share
        anterior = self.pennation_deg - share * self.posterior_minus_anterior_deg
        posterior = anterior + self.posterior_minus_anterior_deg
        return {"posterior": posterior, "marginal": posterior, "anterior": anterior}


@dataclass
class Compartment:
    id: str
    group: str
    solid: BSplineSolid
    link: NestingLink


MAX_LAYERS = 4
CONVERGE = 0.15  # how far the anterior halves' fibres lean towards their shared central line
SHIFT_MAX = 0.18  # W = b + shift t 4 b (1 - b) stays monotone in b for shift < 0.25; the margin keeps fits fold-free


class _Sector:
    """A sector compartment's map from its (a, b, t) to the parent's (U, V, W): across, along, fibre."""

    def __init__(self, v0: float, v1: float, u0: float, u1: float, shift: float, converge: float = 0.0) -> None:
        self.v0, self.v1, self.u0, self.u1, self.shift, self.converge = v0, v1, u0, u1, shift, converge

    def __call__(self, p: np.ndarray) -> np.ndarray:
        a, b, t = p[:, 0], p[:, 1], p[:, 2]
        # converge > 0 pulls fibres towards a = 1 as they run out, < 0 towards a = 0; the sides stay put
        phi = a + self.converge * t * a * (1.0 - a)
        V = self.v0 + (self.v1 - self.v0) * phi
        W = b + self.shift * t * 4.0 * b * (1.0 - b)
        U = self.u0 + (self.u1 - self.u0) * t
        return np.column_stack([U, V, W])  # V unwrapped: the parent's v is periodic


class _Septum:
    """The median septum's map: the parent's cylinder U <= u0."""

    def __init__(self, u0: float) -> None:
        self.u0 = u0

    def __call__(self, p: np.ndarray) -> np.ndarray:
        return np.column_stack([self.u0 * p[:, 0], p[:, 1], p[:, 2]])


def _sub_basis(basis: BSplineBasis, lo: float, hi: float, axis: str) -> BSplineBasis:
    """A clamped basis on [0, 1] whose knots are the parent direction's breakpoints in (lo, hi), rescaled.

    With the parent's degree, a region that is an affine map of that direction is reproduced exactly, and
    one that bends away from it (the sectors' shift) keeps its knot lines close to the parent's."""
    br = basis.breakpoints
    if basis.periodic:   # the knot lines continue round: every period the region can reach
        k = np.arange(np.floor(lo) - 1, np.ceil(hi) + 1)
        br = (br[:-1][None, :] + k[:, None]).ravel()
    eps = 1e-9 * (hi - lo)
    inner = (np.unique(br[(br > lo + eps) & (br < hi - eps)]) - lo) / (hi - lo)
    p = basis.degree
    return BSplineBasis(p, np.concatenate([np.zeros(p + 1), inner, np.ones(p + 1)]), axis=axis)


def _region_bases(parent: BSplineSolid, region) -> tuple[BSplineBasis, ...]:
    """The lattice a compartment starts from: the parent's own knot lines and degrees over the region.

    A sector's (a, b, t) run along the parent's (V, W, U); its t spans are halved once (a sector's few radial
    spans carry the shift, which bends the parent's knot lines across them). The septum is the parent's
    cylinder U <= u0, exactly."""
    bu, bv, bw = parent.bases
    if isinstance(region, _Septum):
        return (_sub_basis(bu, 0.0, region.u0, "u"), bv, bw)
    return (_sub_basis(bv, region.v0, region.v1, "u"), _sub_basis(bw, 0.0, 1.0, "v"),
            _split(_sub_basis(bu, region.u0, region.u1, "w")))


def _split(basis: BSplineBasis, spans=None) -> BSplineBasis:
    """``basis`` with a knot inserted in the middle of each span (of the given span indices, default all)."""
    br = basis.breakpoints
    s = np.arange(br.size - 1) if spans is None else np.unique(np.asarray(spans, dtype=np.int64))
    if s.size == 0:
        return basis
    return BSplineBasis(basis.degree, np.sort(np.concatenate([basis.knots, 0.5 * (br[s] + br[s + 1])])),
                        basis.periodic, axis=basis.axis)


def _fit_region(parent: BSplineSolid, region, bases, topology):
    fit = Fit(bases, topology)
    params = region(fit.sample_parameters)
    solid = fit.solid(parent.evaluate(params))
    params[:, 1] %= 1.0  # the same points, stored in the parent's domain
    return solid, params


REFINE_TRIES = 6
MAX_COMPARTMENT_POINTS = 200_000   # a refinement that would pass this is refused before it is fitted


def _fit_positive(parent: BSplineSolid, region, topology, *, certify: bool = True):
    """Fit a region on the parent's knot lines, halving the spans where det J is not proven positive until it is.

    Only the spans the certificate's samples find folded are split (or, with none folded, those whose bound is
    not positive): a thin corner gets knots where it needs them and the rest of the lattice stays as it was.
    The septum's periodic direction is never split. Without ``certify`` the first fit is returned unchecked
    (the calibration's trial layouts)."""
    bases = _region_bases(parent, region)
    for _ in range(REFINE_TRIES):
        size = int(np.prod([b.n for b in bases]))
        if size > MAX_COMPARTMENT_POINTS:
            raise ParameterError(f"the compartment lattice could not be made fold-free within "
                                 f"{MAX_COMPARTMENT_POINTS} control points (the next would have {size})")
        solid, params = _fit_region(parent, region, bases, topology)
        if not certify or solid.jacobian_certificate().positive:
            return solid, params
        coef, samples = solid.det_bernstein()
        n = len(coef)
        bad = np.flatnonzero(samples.reshape(n, -1).min(axis=1) <= 0.0)
        if bad.size == 0:
            bad = np.flatnonzero(coef.reshape(n, -1).min(axis=1) <= 0.0)
        spans = np.unravel_index(bad, tuple(b.n_spans for b in solid.bases))
        bases = tuple(b if b.periodic else _split(b, spans[k]) for k, b in enumerate(bases))
    raise ParameterError(f"the compartment lattice could not be made fold-free (last tried {solid.shape}, "
                         f"{REFINE_TRIES} refinements)")


def soleus_compartments(parent: BSplineSolid, frame: dict, *, targets: SoleusTargets = SoleusTargets(),
                        parent_id: str = "whole", iterations: int = 6, n_fibres: int = 1000):
    """Model and calibrate the soleus compartments that partition a whole-soleus solid.

    The parent's ``w = 0`` must be its origin (proximal) end and its frame must
    name the anterior direction. Returns ``(compartments, calibration)``; the
    calibration dict records the chosen parameters, the targets and the reached
    figures.
    """
    if parent.topology != "cylinder":
        raise ParameterError("soleus compartments need a cylinder solid (the whole muscle)")
    ant = frame_direction(frame, "anterior")
    if ant is None:
        raise ParameterError("the frame must name the anterior direction (frame.axes)")
    # where around the muscle is anterior: scan V at mid-length
    vs = np.arange(96) / 96
    ring = parent.evaluate(np.column_stack([np.ones(96), vs, np.full(96, 0.5)]))
    centre = parent.evaluate([[0.0, 0.0, 0.5]])[0]
    d = ring - centre
    score = d @ ant / np.linalg.norm(d, axis=1)
    va = float(vs[int(np.argmax(score))])
    angles = targets.angles()
    line = line_of_action([parent])  # compartments are pennate against the whole muscle's line of action
    u0, margin = targets.septum_u, targets.marginal_width_v
    half_ant = 0.1
    shifts = {"posterior": 0.06, "marginal": 0.06, "anterior": 0.1}

    # layers: fibres cross one layer each, so that a fibre at its group's target pennation has about the
    # target length; the count is set per sector from its mean depth (septum to surface) at mid-length
    radius = np.linalg.norm(ring - centre, axis=1)

    def layers_of(v0: float, v1: float, group: str) -> tuple[int, float]:
        inside = ((vs - v0) % 1.0) <= (v1 - v0)
        depth = (1.0 - u0) * float(np.mean(radius[inside])) if inside.any() else (1.0 - u0) * float(radius.mean())
        n = round(depth / (targets.fibre_length_mm * np.sin(np.radians(angles[group]))))
        return int(np.clip(n, 1, MAX_LAYERS)), depth

    sector_layers: dict = {}   # the fibre layers of each sector of the last layout (layers are set per sector)

    def layout(half_ant, shifts):
        a0, a1 = va - half_ant, va + half_ant
        sectors = {
            "anterior_medial": ("anterior", a0, va, CONVERGE),
            "anterior_lateral": ("anterior", va, a1, -CONVERGE),
            "marginal_1": ("marginal", a1, a1 + margin, 0.0),
            "posterior": ("posterior", a1 + margin, a0 - margin + 1.0, 0.0),
            "marginal_2": ("marginal", a0 - margin, a0, 0.0),
        }
        out = {}
        sector_layers.clear()
        for name, (group, v0, v1, conv) in sectors.items():
            layers, _ = layers_of(v0, v1, group)
            sector_layers[name] = layers
            bounds = u0 + (1.0 - u0) * np.arange(layers + 1) / layers
            for k in range(layers):
                cid = name if layers == 1 else f"{name}_{k + 1}"
                out[cid] = (group, _Sector(v0, v1, bounds[k], bounds[k + 1], shifts[group], conv))
        return out

    def measure(half_ant, shifts, certify):
        made = {}
        for cid, (group, reg) in layout(half_ant, shifts).items():
            made[cid] = (group, *_fit_positive(parent, reg, "box", certify=certify))
        per_group: dict = {}
        for group, solid, _ in made.values():
            per_group.setdefault(group, []).append(solid)
        arch = {}
        for g, solids in per_group.items():
            a = group_architecture(solids, n_fibres, 0, line)
            arch[g] = {"fibre_length_mm": a["fibre_length_mm"]["mean"],
                       "attach": a["attachment_angle_deg"]["origin"]["mean"],
                       "pennation": a["pennation_line_of_action_deg"]["mean"], "volume_mm3": a["volume_mm3"]}
        return made, arch

    for _ in range(iterations):
        made, arch = measure(half_ant, shifts, False)
        vol = {g: a["volume_mm3"] for g, a in arch.items()}
        share = (vol["posterior"] + vol["marginal"]) / sum(vol.values())
        for g in shifts:
            # a larger shift gives a smaller angle against the septum: tan(angle) ~ thickness / shift
            shifts[g] = float(np.clip(shifts[g] * np.tan(np.radians(arch[g]["pennation"]))
                                      / np.tan(np.radians(angles[g])), 0.0, SHIFT_MAX))
        half_ant = float(np.clip(half_ant * ((1 - targets.posterior_volume_share) / max(1 - share, 1e-6)),
                                 0.02, 0.3))
    made, arch = measure(half_ant, shifts, True)
    septum, sparams = _fit_positive(parent, _Septum(u0), "cylinder")
    comps = [Compartment("septum", "aponeurosis", septum, NestingLink("septum", parent_id, "sample_points", sparams))]
    for cid, (group, solid, params) in made.items():
        comps.append(Compartment(cid, group, solid, NestingLink(cid, parent_id, "sample_points", params)))
    vol = {g: a["volume_mm3"] for g, a in arch.items()}
    a0, a1 = va - half_ant, va + half_ant
    per_group = {"anterior": (a0, a1), "marginal": (a1, a1 + margin), "posterior": (a1 + margin, a0 - margin + 1.0)}
    layering = {g: dict(zip(("layers", "depth_mm"), layers_of(v0, v1, g), strict=True))
                for g, (v0, v1) in per_group.items()}
    calib = {"septum_u": u0, "layers": layering, "sector_layers": dict(sector_layers),
             "anterior_half_width_v": half_ant, "marginal_width_v": margin,
             "distal_shift_w": shifts, "anterior_v": va,
             "reached": {"posterior_share": (vol["posterior"] + vol["marginal"]) / sum(vol.values()),
                         "fibre_length_mm": {g: a["fibre_length_mm"] for g, a in arch.items()},
                         "pennation_line_of_action_deg": {g: a["pennation"] for g, a in arch.items()},
                         "attachment_angle_deg": {g: a["attach"] for g, a in arch.items()}},
             "targets": {"fibre_length_mm": targets.fibre_length_mm, "pennation_line_of_action_deg": angles,
                         "posterior_share": targets.posterior_volume_share}}
    return comps, calib


def partition_measures(parent: BSplineSolid, children: list[BSplineSolid], *, n: int = 4000, seed: int = 0) -> dict:
    """How well children partition a parent, by sampling: coverage, overlap and the exact volume sum.

    ``n`` points uniform by volume in the parent (parameters drawn by det J
    rejection) are inverted into each child. Returns ``{"coverage", "overlap",
    "volume_sum_ratio", "points"}``: the share of points inside at least one
    child, inside two or more, and the children's exact volumes over the parent's.
    """
    rng = np.random.default_rng(seed)
    pts = []
    need = int(n)
    bound = None
    while need > 0:
        p = rng.random((max(4 * need, 1024), 3))
        J = parent.jacobian(p)
        det = np.einsum("nd,nd->n", J[:, :, 0], np.cross(J[:, :, 1], J[:, :, 2]))
        bound = max(bound or 0.0, float(det.max()))
        keep = p[rng.random(len(p)) * bound < det]
        pts.append(keep[:need])
        need -= len(pts[-1])
    params = np.concatenate(pts)
    x = parent.evaluate(params)
    hits = np.zeros(len(x), dtype=np.int64)
    for c in children:
        _, inside = c.invert(x)
        hits += inside
    vsum = float(sum(c.volume() for c in children))
    return {"coverage": float(np.mean(hits >= 1)), "overlap": float(np.mean(hits >= 2)),
            "volume_sum_ratio": vsum / parent.volume(), "points": int(len(x))}
