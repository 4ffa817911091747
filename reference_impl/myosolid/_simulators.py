"""Muscles that move joints: OpenSim and MuJoCo models built with their own APIs.

Both exports place the muscle in a minimal ankle model (or, for OpenSim, in a
model of the user's) whose geometry comes from the muscle and a few stated
choices (:func:`ankle_model`):

- metres, the document's frame scaled by 0.001 (ground = world = shank frame);
  no gravity, so that the muscle alone moves the joint; a passive ankle spring
  of :data:`ANKLE_STIFFNESS_NM_PER_RAD` and :data:`ANKLE_DAMPING_NMS_PER_RAD`;
- a shank welded to ground holds the muscle's origin and its via points; the
  muscle runs from the origin face to the insertion face and on, along the
  inferior direction, to a heel point on the foot, so that the path from origin
  to heel is the muscle-tendon length (``mtu_length_m``; by default the belly
  plus :data:`DEFAULT_FREE_TENDON_M`); the ankle is a pin (hinge) joint
  :data:`MOMENT_ARM_M` anterior of the heel about the medial-lateral axis, so
  the muscle plantarflexes it;
- one actuator per contractile fibre group (not ``aponeurosis``), or one for the
  whole muscle when it has none or when asked: never both. Maximum (fibre) force
  is PCSA (volume / fibre length) times :data:`SPECIFIC_TENSION_PA`; optimal
  fibre length is the mean fascicle length; pennation is the mean angle against
  the line of action; tendon slack length makes the fibres optimal at the
  neutral pose: path length minus fibre length times cos(pennation). OpenSim's
  minimum activation is 0, so a muscle without excitation pulls only passively.

Superior and anterior come from the document's declared frame; a frame that
does not declare them falls back to the line from insertion to origin as
superior, and the model says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TypedDict

import numpy as np

from ._atomic import replacing
from ._document import Muscle
from ._errors import MyosolidError, ParameterError
from ._fibres import architecture, face_centroid_area
from ._frames import frame_direction
from ._names import identifier
from ._outputs import ExportResult
from ._version import __version__
from ._volmesh import roots

__all__ = ["ankle_model", "AnkleModel", "export_opensim", "export_mujoco", "SPECIFIC_TENSION_PA", "MOMENT_ARM_M",
           "DEFAULT_FREE_TENDON_M", "ANKLE_STIFFNESS_NM_PER_RAD", "ANKLE_DAMPING_NMS_PER_RAD"]

SPECIFIC_TENSION_PA = 0.6e6        # 60 N/cm^2, the value of Rajagopal et al. 2016
MOMENT_ARM_M = 0.05                # heel behind the ankle axis at the neutral pose (Achilles tendon, ~5 cm)
DEFAULT_FREE_TENDON_M = 0.06       # free tendon beyond the belly when no muscle-tendon length is given
ANKLE_STIFFNESS_NM_PER_RAD = 10.0  # passive ankle: tau = -k q - c qdot
ANKLE_DAMPING_NMS_PER_RAD = 0.5


class _Segment(TypedDict):
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]   # Ixx, Iyy, Izz


SHANK: _Segment = {"mass_kg": 3.0, "inertia_kg_m2": (0.041, 0.041, 0.0024)}
FOOT: _Segment = {"mass_kg": 1.0, "inertia_kg_m2": (0.0057, 0.0014, 0.006)}
CONTRACTILE_EXCLUDED = ("aponeurosis", "whole")


@dataclass
class Actuator:
    name: str
    group: str
    shank_points_m: list            # origin, via points, distal end of the belly (on the shank)
    optimal_fibre_length_m: float
    pennation_rad: float
    max_force_N: float              # fibre force (PCSA x specific tension)
    path_length_m: float            # origin to heel at the neutral pose
    tendon_slack_length_m: float


@dataclass
class AnkleModel:
    name: str
    superior: np.ndarray
    anterior: np.ndarray
    axis: np.ndarray                # the pin axis (unit), anterior x superior
    heel_m: np.ndarray
    ankle_m: np.ndarray
    belly_length_m: float
    mtu_length_m: float
    actuators: list = field(default_factory=list)
    frame: str = "declared"
    licence: dict = field(default_factory=dict)   # the document's licence and attribution (Muscle.licence)

    def description(self) -> str:
        return (f"Myosolid {__version__} ankle model of '{self.name}': metres, the document's frame x 0.001; "
                f"no gravity; shank welded to ground; foot on a pin joint about {_v(self.axis)} at {_v(self.ankle_m)}; "
                f"heel {MOMENT_ARM_M} m posterior of the axis; muscle-tendon length {self.mtu_length_m:.4f} m "
                f"(belly {self.belly_length_m:.4f} m); superior/anterior {self.frame}; passive ankle "
                f"{ANKLE_STIFFNESS_NM_PER_RAD} Nm/rad, {ANKLE_DAMPING_NMS_PER_RAD} Nm s/rad; maximum force = PCSA x "
                f"{SPECIFIC_TENSION_PA / 1e4:.0f} N/cm^2"
                + "".join(f"; geometry {k}: {v}" for k, v in self.licence.items()))


def _v(x) -> str:
    return "(" + ", ".join(f"{float(c):.4g}" for c in x) + ")"


def _unit(x):
    return np.asarray(x, dtype=float) / np.linalg.norm(x)


def _centre_curve(solid, n: int = 3) -> np.ndarray:
    u = 0.0 if solid.topology == "cylinder" else 0.5
    return solid.evaluate(np.column_stack([np.full(n, u), np.full(n, 0.5), np.linspace(0, 1, n + 2)[1:-1]]))


def _polyline(points) -> float:
    p = np.asarray(points, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def ankle_model(muscle: Muscle, *, mtu_length_m: float | None = None, actuators: str = "groups",
                n_fibres: int = 1000) -> AnkleModel:
    """The geometry and muscle parameters both simulator exports build (see the module notes).

    Raises
    ------
    MyosolidError
        ``EXPORT_MTU_LENGTH`` when ``mtu_length_m`` is not longer than the belly or more than three
        times it (a value in mm or cm, say).
    """
    if actuators not in ("groups", "whole"):
        raise ParameterError(f"actuators: got {actuators!r}; need 'groups' or 'whole'")
    root = max(roots(muscle), key=lambda i: muscle.solids[i].solid.volume())
    whole = muscle.solids[root].solid
    c0, c1 = face_centroid_area(whole, 0.0)[0] * 1e-3, face_centroid_area(whole, 1.0)[0] * 1e-3
    belly = [c0, *(_centre_curve(whole) * 1e-3), c1]
    belly_length = _polyline(belly)
    if mtu_length_m is None:
        mtu = belly_length + DEFAULT_FREE_TENDON_M
    else:
        mtu = float(mtu_length_m)
        if not (np.isfinite(mtu) and belly_length < mtu <= 3.0 * belly_length):
            guess = ""
            for unit, scale in (("millimetres", 1000.0), ("centimetres", 100.0)):
                x = mtu / scale
                if np.isfinite(mtu) and 0.5 * belly_length < x <= 3.0 * belly_length:
                    guess = (f"; {mtu:g} looks like {unit}: try {x:g}" if x > belly_length else
                             f"; {mtu:g} looks like {unit} ({x:g} m), but that is shorter than the belly")
                    break
            raise MyosolidError(f"--mtu-length {mtu:g} m: the belly runs {belly_length:.3f} m "
                                f"from origin to insertion, so the muscle-tendon length (metres) must be more than "
                                f"that and at most {3 * belly_length:.3f} m{guess}", code="EXPORT_MTU_LENGTH")
    side = muscle.muscle.get("side")
    S, A = frame_direction(muscle.frame, "superior", side), frame_direction(muscle.frame, "anterior", side)
    how = "declared"
    if S is None:
        S = _unit(c0 - c1) if muscle.muscle.get("origin", "proximal") == "proximal" else _unit(c1 - c0)
        how = "assumed (superior along the line from insertion to origin)"
    if A is None:
        trial = np.eye(3)[int(np.argmin(np.abs(S)))]
        A = _unit(trial - (trial @ S) * S)
        how += "; anterior assumed (the frame declares none)"
    A = _unit(A - (A @ S) * S)
    axis = _unit(np.cross(A, S))
    heel = c1 - (mtu - belly_length) * S
    ankle = heel + MOMENT_ARM_M * A
    name = identifier(muscle.muscle.get("name"), fallback="muscle")
    model = AnkleModel(name, S, A, axis, heel, ankle, belly_length, mtu, frame=how, licence=muscle.licence())

    arch = architecture(muscle, n_fibres=n_fibres)
    groups = {g: ids for g, ids in muscle.fibre_groups().items() if g not in CONTRACTILE_EXCLUDED}
    rows = []
    for g, ids in groups.items():
        a = arch["groups"][g]
        rows.append({"group": g, "ids": ids, "lopt": a["fibre_length_mm"]["mean"] * 1e-3,
                     "pen": float(np.radians(a["pennation_line_of_action_deg"]["mean"])),
                     "fmax": a["pcsa_mm2"]["volume_over_length"] * 1e-6 * SPECIFIC_TENSION_PA})
    if not rows:          # no compartments: the solid's own fibres (along w, the whole length) make the muscle
        a = arch["solids"][root]
        rows = [{"group": "whole", "ids": [root], "lopt": a["fibre_length_mm"]["mean"] * 1e-3,
                 "pen": float(np.radians(a["pennation_line_of_action_deg"]["mean"])),
                 "fmax": a["pcsa_mm2"]["volume_over_length"] * 1e-6 * SPECIFIC_TENSION_PA}]
        model.frame += "; no compartments: fibres run the solid's whole length"
    elif actuators == "whole":  # the compartments lumped: forces add, lengths and angles weighted by force
        f = np.array([r["fmax"] for r in rows])
        rows = [{"group": "whole", "ids": [root], "fmax": float(f.sum()),
                 "lopt": float(np.dot(f, [r["lopt"] for r in rows]) / f.sum()),
                 "pen": float(np.dot(f, [r["pen"] for r in rows]) / f.sum())}]
    # every actuator follows the belly (origin face, centre curve, insertion face of the whole muscle), moved
    # across the line of action to where its compartments lie, then the shared tendon to the heel
    line = _unit(c1 - c0)
    centre = _volume_centroid([whole]) * 1e-3
    for r in rows:
        shift = _volume_centroid([muscle.solids[i].solid for i in r["ids"]]) * 1e-3 - centre
        shift -= (shift @ line) * line
        pts = [np.asarray(p, dtype=float) + shift for p in belly]
        length = _polyline([*pts, heel])
        slack = length - r["lopt"] * np.cos(r["pen"])
        if not (r["fmax"] > 0 and r["lopt"] > 0 and 0 <= r["pen"] < np.pi / 2 and slack > 0):
            raise MyosolidError(f"group {r['group']!r}: no valid muscle parameters (force {r['fmax']:.4g} N, fibre "
                                f"{r['lopt']:.4g} m, pennation {r['pen']:.4g} rad, tendon slack {slack:.4g} m)",
                                code="EXPORT_MUSCLE_INVALID")
        model.actuators.append(Actuator(f"{name}_{r['group']}", r["group"], pts, float(r["lopt"]), float(r["pen"]),
                                        float(r["fmax"]), float(length), float(slack)))
    return model


def _volume_centroid(solids) -> np.ndarray:
    """Centroid (mm) of solids taken together: midpoint rule on a 6 x 16 x 16 parameter grid, det J weights."""
    acc, tot = np.zeros(3), 0.0
    g = [(np.arange(n) + 0.5) / n for n in (6, 16, 16)]
    p = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    for s in solids:
        x, J = s.position_and_jacobian(p)
        d = np.abs(np.linalg.det(J))
        acc, tot = acc + (x * d[:, None]).sum(0), tot + d.sum()
    return acc / tot


def _row(a: Actuator) -> dict:
    return {**a.__dict__, "shank_points_m": [p.tolist() for p in a.shank_points_m]}


def _summary(model: AnkleModel) -> list[str]:
    out = [f"ankle model: pin about {_v(model.axis)} at {_v(model.ankle_m)} m, heel {_v(model.heel_m)} m; "
           f"muscle-tendon {model.mtu_length_m:.4f} m (belly {model.belly_length_m:.4f} m); frame {model.frame}"]
    for a in model.actuators:
        out.append(f"{a.name}: Fmax {a.max_force_N:.0f} N, optimal fibre {a.optimal_fibre_length_m * 1e3:.1f} mm, "
                   f"pennation {np.degrees(a.pennation_rad):.1f} deg, tendon slack {a.tendon_slack_length_m:.4f} m")
    return out


# --------------------------------------------------------------------- OpenSim
def _osim_ankle(osim, model: AnkleModel):
    V = lambda p: osim.Vec3(*map(float, p))  # noqa: E731
    m = osim.Model()
    m.setName(model.name)
    m.set_credits(model.description())
    m.setGravity(osim.Vec3(0, 0, 0))
    shank = osim.Body("shank", SHANK["mass_kg"], osim.Vec3(0), osim.Inertia(*SHANK["inertia_kg_m2"]))
    foot_com = MOMENT_ARM_M * model.anterior  # forward of the ankle, in the foot frame (aligned with ground)
    foot = osim.Body("foot", FOOT["mass_kg"], V(foot_com), osim.Inertia(*FOOT["inertia_kg_m2"]))
    m.addBody(shank)
    m.addBody(foot)
    m.addJoint(osim.WeldJoint("shank_weld", m.getGround(), osim.Vec3(0), osim.Vec3(0), shank, osim.Vec3(0),
                              osim.Vec3(0)))
    R = osim.Rotation()
    R.setRotationFromOneAxis(osim.UnitVec3(V(model.axis)), osim.CoordinateAxis(2))  # the pin turns about its Z
    eul = R.convertRotationToBodyFixedXYZ()
    # the 7-argument constructor makes (and owns) both offset frames: the foot frame sits at the ankle
    pin = osim.PinJoint("ankle", shank, V(model.ankle_m), eul, foot, osim.Vec3(0), eul)
    c = pin.upd_coordinates(0)
    c.setName("ankle_angle")
    c.setRangeMin(-1.0)
    c.setRangeMax(1.0)
    c.setDefaultValue(0.0)
    m.addJoint(pin)
    spring = osim.SpringGeneralizedForce("ankle_angle")
    spring.setName("ankle_passive")
    spring.setStiffness(ANKLE_STIFFNESS_NM_PER_RAD)
    spring.setViscosity(ANKLE_DAMPING_NMS_PER_RAD)
    spring.setRestLength(0.0)
    m.addForce(spring)
    m.finalizeConnections()
    return m


def _osim_add_muscles(osim, m, model: AnkleModel, origin_body: str, insertion_body: str) -> None:
    V = lambda p: osim.Vec3(*map(float, p))  # noqa: E731
    bodies = m.getBodySet()
    for b, flag in ((origin_body, "--origin-body"), (insertion_body, "--insertion-body")):
        if not bodies.contains(b):
            names = [bodies.get(i).getName() for i in range(bodies.getSize())]
            raise ParameterError(f"{flag} {b}: no such body in the model; it has {', '.join(names) or 'none'}")
    state = m.initSystem()
    ground = m.getGround()
    ob, ib = bodies.get(origin_body), bodies.get(insertion_body)
    # every point in its body's frame first: adding a force invalidates the system the conversion needs
    paths = []
    for a in model.actuators:
        pts = [*a.shank_points_m, model.heel_m]
        paths.append([(ib if k == len(pts) - 1 else ob,
                       ground.findStationLocationInAnotherFrame(state, V(p), ib if k == len(pts) - 1 else ob))
                      for k, p in enumerate(pts)])
    for a, path in zip(model.actuators, paths, strict=True):
        mus = osim.Millard2012EquilibriumMuscle(a.name, a.max_force_N, a.optimal_fibre_length_m,
                                                a.tendon_slack_length_m, a.pennation_rad)
        mus.setMinimumActivation(0.0)  # no excitation, no active force (the damped fibre model allows 0)
        for k, (body, local) in enumerate(path):
            mus.addNewPathPoint(f"{a.name}-p{k}", body, osim.Vec3(local[0], local[1], local[2]))
        m.addForce(mus)
    m.finalizeConnections()


def export_opensim(muscle: Muscle, path, *, mtu_length_m: float | None = None, actuators: str = "groups",
                   into=None, origin_body: str = "shank", insertion_body: str = "foot",
                   n_fibres: int = 1000) -> ExportResult:
    """OpenSim 4 model built with the ``opensim`` API: the minimal ankle model of the module notes with one
    ``Millard2012EquilibriumMuscle`` per fibre group, or the muscle(s) added to the model ``into`` (points
    taken in its ground frame at its default pose, on ``origin_body`` and ``insertion_body``). The model is
    finalized and initialised, written, and read back and initialised again before it takes its name."""
    import opensim as osim

    osim.Logger.setLevelString("error")
    osim.Logger.removeFileSink()
    path = Path(path)
    model = ankle_model(muscle, mtu_length_m=mtu_length_m, actuators=actuators, n_fibres=n_fibres)
    if into is not None:
        into = Path(into)
        if not into.is_file():
            raise MyosolidError(f"{into}: no such model", code="FILE_UNREADABLE")
        m = osim.Model(str(into))
    else:
        m = _osim_ankle(osim, model)
    _osim_add_muscles(osim, m, model, origin_body, insertion_body)
    m.initSystem()
    with replacing(path) as tmp:
        m.printToXML(str(tmp))
        back = osim.Model(str(tmp))
        back.initSystem()
        if back.getMuscles().getSize() < len(model.actuators):
            raise MyosolidError(f"{path}: the written model lost muscles", code="EXPORT_MUSCLE_INVALID")
    lines = _summary(model) if into is None else [f"added {len(model.actuators)} muscles to {into} "
                                                  f"({origin_body} to {insertion_body})"] + _summary(model)[1:]
    return ExportResult(path, lines, {"actuators": [_row(a) for a in model.actuators],
                                      "mtu_length_m": model.mtu_length_m, "belly_length_m": model.belly_length_m})


# ---------------------------------------------------------------------- MuJoCo
def export_mujoco(muscle: Muscle, path, *, mtu_length_m: float | None = None, actuators: str = "groups",
                  n_fibres: int = 1000) -> ExportResult:
    """MJCF built with ``mujoco.MjSpec``: the minimal ankle model of the module notes, sites along each
    actuator's path, a spatial tendon and a ``muscle`` actuator per fibre group (force = PCSA x specific
    tension x cos(pennation), along the tendon), optimal fibre length, pennation and tendon slack length as
    ``numeric`` fields. The compiler computes each muscle's length range over the joint's range; its
    force-length range is set so that the neutral pose is at the optimal length (MuJoCo's muscle has a rigid
    tendon, so it moves the joint further than OpenSim's compliant one). Compiled, written, and read back
    from the file before it takes its name."""
    import mujoco

    path = Path(path)
    model = ankle_model(muscle, mtu_length_m=mtu_length_m, actuators=actuators, n_fibres=n_fibres)
    spec = mujoco.MjSpec()
    spec.modelname = model.name
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.compiler.degree = False       # MjSpec angles are in degrees unless told
    spec.compiler.LRopt.mode = mujoco.mjtLRMode.mjLRMODE_MUSCLE
    spec.add_text(name="myosolid", data=model.description())
    shank = spec.worldbody.add_body(name="shank", pos=[0.0, 0.0, 0.0])
    top = model.actuators[0].shank_points_m[0]
    shank.add_geom(name="shank_geom", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.02, 0, 0],
                   fromto=[*map(float, top + 0.03 * model.anterior), *map(float, model.ankle_m)],
                   mass=SHANK["mass_kg"], contype=0, conaffinity=0)
    foot = shank.add_body(name="foot", pos=[float(x) for x in model.ankle_m])
    foot.add_joint(name="ankle", type=mujoco.mjtJoint.mjJNT_HINGE, pos=[0, 0, 0],
                   axis=[float(x) for x in model.axis], stiffness=ANKLE_STIFFNESS_NM_PER_RAD,
                   damping=ANKLE_DAMPING_NMS_PER_RAD, limited=mujoco.mjtLimited.mjLIMITED_TRUE, range=[-1.0, 1.0])
    toe = 0.15 * model.anterior - 0.03 * model.superior
    foot.add_geom(name="foot_geom", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.02, 0, 0],
                  fromto=[*map(float, model.heel_m - model.ankle_m), *map(float, toe)], mass=FOOT["mass_kg"],
                  contype=0, conaffinity=0)
    foot.add_site(name="heel", pos=[float(x) for x in model.heel_m - model.ankle_m], size=[0.004, 0, 0])
    for a in model.actuators:
        names = []
        for k, p in enumerate(a.shank_points_m):
            names.append(f"{a.name}_s{k}")
            shank.add_site(name=names[-1], pos=[float(x) for x in p], size=[0.003, 0, 0])
        ten = spec.add_tendon(name=f"{a.name}_tendon")
        for n in [*names, "heel"]:
            ten.wrap_site(n)
        act = spec.add_actuator(name=a.name, target=f"{a.name}_tendon", trntype=mujoco.mjtTrn.mjTRN_TENDON)
        act.set_to_muscle(timeconst=[0.01, 0.04], tausmooth=0.0, range=[0.75, 1.05],
                          force=float(a.max_force_N * np.cos(a.pennation_rad)))
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.ctrlrange = [0.0, 1.0]
        spec.add_numeric(name=f"{a.name}_optimal_fiber_length", data=[a.optimal_fibre_length_m])
        spec.add_numeric(name=f"{a.name}_pennation_at_optimal", data=[a.pennation_rad])
        spec.add_numeric(name=f"{a.name}_tendon_slack_length", data=[a.tendon_slack_length_m])
    # MuJoCo's muscle is scale-free with a rigid tendon: its length range comes from the joint's range, and
    # its force-length range is placed so that the neutral pose sits at the optimal length, as in OpenSim
    compiled = spec.compile()
    data = mujoco.MjData(compiled)
    mujoco.mj_forward(compiled, data)
    width = 0.3
    for k, act in enumerate(spec.actuators):
        lo, hi = (float(x) for x in compiled.actuator_lengthrange[k])
        neutral = float(data.ten_length[k])
        r0 = float(np.clip(1.0 - width * (neutral - lo) / (hi - lo), 0.55, 0.99))
        act.lengthrange = [lo, hi]
        act.gainprm[0:2] = [r0, r0 + width]
        act.biasprm[0:2] = [r0, r0 + width]
    spec.compiler.LRopt.useexisting = True
    spec.compile()
    with replacing(path) as tmp:
        tmp.write_text(spec.to_xml())
        back = mujoco.MjModel.from_xml_path(str(tmp))
        if back.nu != len(model.actuators) or np.any(back.actuator_gainprm[:, 2] <= 0) \
                or np.any(back.actuator_lengthrange[:, 1] <= back.actuator_lengthrange[:, 0]):
            raise MyosolidError(f"{path}: the written model has a muscle without a positive force or length range",
                                code="EXPORT_MUSCLE_INVALID")
    return ExportResult(path, _summary(model), {"actuators": [_row(a) for a in model.actuators],
                                                "mtu_length_m": model.mtu_length_m})
