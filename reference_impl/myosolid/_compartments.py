"""Modelled soleus compartments: marginal, posterior and anterior solids nested in the whole muscle.

No real compartment boundaries or fibre coordinates are available for the
Visible Human meshes, so the compartments and their fibre paths are modelled
(and say so in provenance), then calibrated against published architecture
(Bolsterlee et al. 2018: posterior compartments about 80 % of the volume,
fascicles about 37 mm, pennation about 31 degrees with the posterior about 12
degrees above the anterior).

Each compartment is a box solid defined in the whole muscle's (U, V, W) space
and therefore nested in it (stored as sample parameters, so it follows every
deformation of the whole muscle):

* its origin face (w = 0) lies on the deep aponeurosis, the iso-surface
  U = u_deep; its insertion face (w = 1) on the superficial surface U = 1;
* a fibre runs from (u_deep, V, W) to (1, V + tilt, W + shift): the distal
  shift sets the pennation against the aponeuroses, and the anterior
  compartment's two halves tilt towards their shared central line (a
  bipennate arrangement around the central tendon);
* the posterior compartment spans the posterior side of V, the anterior one
  the anterior side, and two marginal strips lie at the medial and lateral
  margins between them.

``u_deep`` is set so that the mean fibre length is the target; each group's
shift so that its mean attachment angle (the fibre against the tangent plane
of the aponeurosis, after Agur et al. 2003) is the target; the anterior width
so that the posterior compartments (posterior and marginal) hold the target
share of the volume.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._basis import BSplineBasis, uniform_knots
from ._document import NestingLink
from ._errors import ParameterError
from ._fibres import _architecture_of
from ._fit import Fit
from ._solid import BSplineSolid

__all__ = ["SoleusTargets", "soleus_compartments", "Compartment", "frame_direction"]

U_DEEP_MIN = 0.3  # the deep aponeurosis stays clear of the axis, where the radial parameter degenerates


@dataclass(frozen=True)
class SoleusTargets:
    """Published architecture to calibrate against (Bolsterlee et al. 2018, PeerJ 6:e4610)."""

    fibre_length_mm: float = 37.0
    pennation_deg: float = 31.0
    posterior_minus_anterior_deg: float = 12.0
    posterior_volume_share: float = 0.80
    marginal_share_of_posterior: float = 0.10

    def angles(self) -> dict:
        # volume-weighted mean 31 with posterior - anterior = 12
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


def frame_direction(frame: dict, name: str) -> np.ndarray | None:
    """Unit vector of an anatomical direction in a document frame (from ``frame.axes``), or None."""
    axes = (frame or {}).get("axes") or {}
    for a, d in axes.items():
        for want, sign in ((name, 1.0), (_opposite(name), -1.0)):
            if d == want:
                v = np.zeros(3)
                v["xyz".index(a)] = sign
                return v
    return None


def _opposite(d: str) -> str:
    return {"anterior": "posterior", "posterior": "anterior", "superior": "inferior", "inferior": "superior",
            "left": "right", "right": "left"}.get(d, d)


class _Region:
    """A compartment's map from its (u, v, w) to the parent's (U, V, W)."""

    def __init__(self, v0, v1, w0, w1, u_deep, shift, tilt, tilt_towards=None):
        self.v0, self.v1, self.w0, self.w1 = v0, v1, w0, w1
        self.u_deep, self.shift, self.tilt, self.towards = u_deep, shift, tilt, tilt_towards

    def __call__(self, p: np.ndarray) -> np.ndarray:
        a, b, t = p[:, 0], p[:, 1], p[:, 2]
        V = self.v0 + (self.v1 - self.v0) * a
        if self.towards is not None:  # converge on the central line along the fibre (bipennate)
            V = V + self.tilt * t * (self.towards - V)
        W = self.w0 + (self.w1 - self.w0) * b + self.shift * t
        U = self.u_deep + (1.0 - self.u_deep) * t
        return np.column_stack([U, V, W])  # V unwrapped: the parent's v is periodic


def _child(parent: BSplineSolid, region: _Region, degree=(2, 2, 2)):
    # as fine across (V) as the parent is around, and along the muscle (W) as the parent
    n_across = max(4, int(np.ceil(1.5 * parent.shape[1] * abs(region.v1 - region.v0))) + 3)
    n_along = max(6, int(np.ceil(2 * (parent.shape[2] - 3) * abs(region.w1 - region.w0))) + 3)
    shape = (n_across, n_along, 5)
    bases = tuple(BSplineBasis(p, uniform_knots(n, p), axis=a) for n, p, a in zip(shape, degree, "uvw"))
    fit = Fit(bases, "box")
    params = region(fit.sample_parameters)
    solid = fit.solid(parent.evaluate(params))
    params[:, 1] %= 1.0  # the same points, stored in the parent's domain
    return solid, params


def _volume_in(parent: BSplineSolid, v0, v1, u_deep, n=24) -> float:
    """Volume of the parent over U in [u_deep, 1], V in [v0, v1] (mod 1), all W (Gauss on a fine grid)."""
    g, wg = np.polynomial.legendre.leggauss(6)
    def rule(lo, hi, k):
        e = np.linspace(lo, hi, k + 1)
        x = (0.5 * (e[1:, None] - e[:-1, None]) * g + 0.5 * (e[1:, None] + e[:-1, None])).ravel()
        w = (0.5 * (e[1:, None] - e[:-1, None]) * wg).ravel()
        return x, w
    (u, wu), (v, wv), (w, ww) = rule(u_deep, 1.0, 4), rule(v0, v1, n), rule(0.0, 1.0, 16)
    J = parent.jacobian_grid(u, v % 1.0, w)
    det = np.einsum("...d,...d->...", J[..., 0], np.cross(J[..., 1], J[..., 2]))
    return float(np.einsum("abc,a,b,c->", det, wu, wv, ww))


def soleus_compartments(parent: BSplineSolid, frame: dict, *, targets: SoleusTargets = SoleusTargets(),
                        parent_id: str = "whole", iterations: int = 6, n_fibres: int = 1000):
    """Model and calibrate the marginal, posterior and anterior compartments inside a whole-soleus solid.

    Returns ``(compartments, calibration)``; the calibration dict records the
    chosen parameters and the reached figures.
    """
    if parent.topology != "cylinder":
        raise ParameterError("soleus compartments need a cylinder solid (the whole muscle)")
    ant = frame_direction(frame, "anterior")
    inf = frame_direction(frame, "inferior")
    if ant is None or inf is None:
        raise ParameterError("the frame must name the anterior and inferior directions (frame.axes)")
    # where around the muscle is anterior: scan V at mid-length
    vs = np.arange(96) / 96
    ring = parent.evaluate(np.column_stack([np.ones(96), vs, np.full(96, 0.5)]))
    centre = parent.evaluate([[0.0, 0.0, 0.5]])[0]
    d = ring - centre
    score = d @ ant / np.linalg.norm(d, axis=1)
    va = float(vs[int(np.argmax(score))])
    # distal is the direction of increasing w if w runs towards inferior
    w_dir = parent.evaluate([[0.0, 0.0, 1.0]])[0] - parent.evaluate([[0.0, 0.0, 0.0]])[0]
    distal = 1.0 if w_dir @ inf > 0 else -1.0
    angles = targets.angles()
    w0, w1 = 0.12, 0.88  # the compartments stay clear of the tips, where sections are small
    u_deep, half_ant = 0.55, 0.18
    margin = 0.03
    shifts = {"posterior": 0.05 * distal, "marginal": 0.05 * distal, "anterior": 0.03 * distal}
    total = parent.volume()

    def regions(u_deep, half_ant, shifts):
        a0, a1 = va - half_ant, va + half_ant
        p0, p1 = a1 + margin, a0 + 1.0 - margin
        wr0 = w0 - min(0.0, min(shifts.values()))
        wr1 = w1 - max(0.0, max(shifts.values()))
        return {
            "anterior_medial": ("anterior", _Region(a0, va, wr0, wr1, u_deep, shifts["anterior"], 0.35, va)),
            "anterior_lateral": ("anterior", _Region(va, a1, wr0, wr1, u_deep, shifts["anterior"], 0.35, va)),
            "posterior": ("posterior", _Region(p0, p1, wr0, wr1, u_deep, shifts["posterior"], 0.0)),
            "marginal_1": ("marginal", _Region(a1, a1 + margin, wr0, wr1, u_deep, shifts["marginal"], 0.0)),
            "marginal_2": ("marginal", _Region(a0 - margin, a0, wr0, wr1, u_deep, shifts["marginal"], 0.0)),
        }

    def measure(u_deep, half_ant, shifts):
        made = {}
        for cid, (group, reg) in regions(u_deep, half_ant, shifts).items():
            made[cid] = (group, *_child(parent, reg))
        per_group = {}
        for cid, (group, solid, _) in made.items():
            per_group.setdefault(group, []).append(solid)
        arch = {}
        for g, solids in per_group.items():
            a = _architecture_of(solids, n_fibres, 0)
            arch[g] = {"fibre_length_mm": a["fibre_length_mm"], "attach": a["attachment_angle_deg"]["origin"]["mean"],
                       "volume_mm3": a["volume_mm3"]}
        return made, arch

    for _ in range(iterations):
        made, arch = measure(u_deep, half_ant, shifts)
        vol = {g: a["volume_mm3"] for g, a in arch.items()}
        share = (vol["posterior"] + vol["marginal"]) / sum(vol.values())
        lf = np.average([a["fibre_length_mm"]["mean"] for a in arch.values()], weights=list(vol.values()))
        # fibre length scales with the shell thickness (1 - u_deep) and the shifts
        u_deep = float(np.clip(1.0 - (1.0 - u_deep) * (targets.fibre_length_mm / lf) ** 0.8, U_DEEP_MIN, 0.9))
        for g in shifts:
            got = arch[g]["attach"]
            want = angles[g]
            # steeper shift -> smaller angle against the aponeurosis: tan(angle) ~ thickness / shift
            shifts[g] = float(shifts[g] * np.tan(np.radians(got)) / np.tan(np.radians(want)))
        half_ant = float(np.clip(half_ant * ((1 - targets.posterior_volume_share) / max(1 - share, 1e-6)) ** 0.7,
                                 0.05, 0.3))
    made, arch = measure(u_deep, half_ant, shifts)
    comps = []
    for cid, (group, solid, params) in made.items():
        comps.append(Compartment(cid, group, solid, NestingLink(cid, parent_id, "sample_points", params)))
    vol = {g: a["volume_mm3"] for g, a in arch.items()}
    calib = {"u_deep": u_deep, "anterior_half_width_v": half_ant, "distal_shift_w": shifts,
             "anterior_v": va, "w_range": [w0, w1],
             "reached": {"posterior_share": (vol["posterior"] + vol["marginal"]) / sum(vol.values()),
                         "compartments_share_of_muscle": sum(vol.values()) / total,
                         "fibre_length_mm": {g: a["fibre_length_mm"]["mean"] for g, a in arch.items()},
                         "attachment_angle_deg": {g: a["attach"] for g, a in arch.items()}},
             "targets": {"fibre_length_mm": targets.fibre_length_mm, "attachment_angle_deg": angles,
                         "posterior_share": targets.posterior_volume_share}}
    return comps, calib
