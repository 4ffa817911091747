"""Animation: one call per frame moves the muscle, keeps its volume, carries its compartments, and checks it.

An :class:`Animation` holds everything a frame needs, built once: the
viscoelastic network on the root solid's samples (its global matrix factorised
once), the exact volume rule, the root's fit (kept factors), the nesting tables
and every child's fit, the boundary tessellation's basis tables and an
incremental fold monitor. :meth:`Animation.step` then runs

1. the network step (attachments fixed, a driven insertion, external forces),
2. the volume constraint (the refitted solid keeps its rest volume; fixed
   samples do not move),
3. the refit of the root solid through the samples,
4. the nested solids (and common points) carried with it,
5. the boundary tessellation of the root through the kept basis tables,
6. the fold check, on the spans whose motion could have changed the sign,

and returns a :class:`Frame` with the solids, the vertex positions, the
measured volume error and drift of the fixed samples, the fold report and the
time each stage took.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ._deform import ViscoelasticNetwork, progress_printer
from ._document import Muscle
from ._errors import ParameterError, ShapeError
from ._fibres import line_of_action
from ._folds import FoldMonitor, FoldReport
from ._nesting import Nesting, kept_fit
from ._solid import BSplineSolid
from ._tessellate import BoundaryTessellation
from ._typing import ArrayLike, FloatArray

__all__ = ["Animation", "Frame", "MUSCLE_DENSITY"]

MUSCLE_DENSITY = 1.06e-9
"""Mammalian skeletal muscle, 1.06 g/cm^3 (Mendez and Keys 1960), in t/mm^3 (the mass unit of mm, N and s)."""


@dataclass(frozen=True)
class Frame:
    """The result of one :meth:`Animation.step`.

    Attributes
    ----------
    index, time : int, float
        Frame number (from 1) and simulated time (s).
    solids : dict of str to BSplineSolid
        The root solid and every solid carried with it this frame.
    positions : ndarray, shape (n_vertices, 3)
        The root's boundary tessellation (a copy; ``Animation.tessellation.faces`` are its triangles).
    volume_mm3, volume_error : float
        The root's exact volume after the frame and its relative difference from the target.
    fixed_drift_mm : float
        Largest distance of a fixed sample from where it was held (0 when attachments are honoured).
    folds : FoldReport or None
        The fold check of the root solid (None when the animation does not check).
    timings_ms : dict of str to float
        Wall time of each stage of the frame.
    """

    index: int
    time: float
    solids: dict
    positions: FloatArray
    volume_mm3: float
    volume_error: float
    fixed_drift_mm: float
    folds: FoldReport | None
    timings_ms: dict = field(default_factory=dict)

    @property
    def folded(self) -> bool:
        """True when the fold check found det J <= 0 somewhere."""
        return self.folds is not None and self.folds.status == "folded"


def _root_id(muscle: Muscle) -> str:
    children = {link.child for link in muscle.nesting}
    roots = [k for k in muscle.solids if k not in children]
    if not roots:
        raise ParameterError("the muscle has no root solid (every solid is nested)")
    return max(roots, key=lambda k: muscle.solids[k].solid.volume())


class Animation:
    """Interactive deformation of a muscle (or one solid), frame by frame.

    Parameters
    ----------
    muscle : Muscle or BSplineSolid
        A loaded document (its root solid is animated and its nested solids follow) or a single solid.
    solid_id : str, optional
        Which root solid to animate (default: the largest solid that is not nested).
    stiffness, damping : float or array_like
        The material. A number is the stiffness (N/mm) and damping (N s/mm) of
        a unit of the median rest length; each unit gets it scaled by
        ``(L_median / L)^2`` for its rest length ``L``, so that every unit
        resists the same strain alike, as one uniform material does (uniform
        per-unit values let the tiny cells of a tapering end collapse under a
        few millimetres of pull). An array is one value per unit, used as given.
    mass : float or array_like, optional
        Per node, in tonnes (the mass unit of mm, N and s). Default: the solid's
        mass at ``density``, lumped equally on the nodes.
    density : float
        t/mm^3 (default 1.06e-9, i.e. 1.06 g/cm^3, mammalian skeletal muscle,
        Mendez and Keys 1960).
    dt : float
        Time step (s).
    iterations : int
        Local/global iterations of the network per frame.
    keep_volume : bool
        Keep the root's rest volume every frame.
    nested : bool
        Carry the nested solids (and ``common`` points) every frame.
    resolution : int
        Segments per face direction of the boundary tessellation.
    check_folds : bool
        Run the fold monitor every frame.
    common : sequence of (str, str, CommonPoints)
        Common points between solids, applied in the same update (:class:`Nesting`).
    fix_origin : bool
        Hold the origin face (w = 0) of the root where it is.

    Examples
    --------
    >>> import myosolid as ms
    >>> anim = ms.Animation(ms.cylinder(10.0, 80.0, shape=(4, 8, 8), degree=2), check_folds=False)
    >>> anim.pull_insertion(2.0, steps=10)
    >>> frames = anim.run(10)
    >>> frames[-1].volume_error < 1e-12, frames[-1].fixed_drift_mm, frames[-1].folded
    (True, 0.0, False)
    """

    def __init__(self, muscle: Muscle | BSplineSolid, *, solid_id: str | None = None, stiffness=50.0,
                 damping=0.5, mass=None, density: float = MUSCLE_DENSITY, dt: float = 0.01, iterations: int = 3,
                 keep_volume: bool = True,
                 nested: bool = True, resolution: int = 32, check_folds: bool = True, common=(),
                 fix_origin: bool = True) -> None:
        if isinstance(muscle, BSplineSolid):
            self.muscle = None
            self.solid_id = solid_id or "solid"
            rest = muscle
        else:
            self.muscle = muscle
            self.solid_id = solid_id or _root_id(muscle)
            if self.solid_id not in muscle.solids:
                raise ParameterError(f"solid_id: no solid {self.solid_id!r} in the muscle (it has "
                                     f"{', '.join(muscle.solids)})")
            parent = {link.child: link.parent for link in muscle.nesting}
            if self.solid_id in parent:
                raise ParameterError(f"solid_id: {self.solid_id!r} is nested in {parent[self.solid_id]!r}, which "
                                     "carries it: animate a solid that is not nested")
            rest = muscle.solids[self.solid_id].solid
        self.dt = float(dt)
        if not self.dt > 0 or not np.isfinite(self.dt):
            raise ParameterError(f"dt: got {dt}; need a finite dt > 0")
        self.rest = rest
        self.fit = kept_fit(rest)
        self.rest_samples = rest.evaluate(self.fit.sample_parameters)
        self.network = ViscoelasticNetwork(self.fit, self.rest_samples, iterations=iterations)
        net = self.network
        if not (np.isfinite(density) and density > 0):
            raise ParameterError(f"density: got {density}; need a finite density > 0 (t/mm^3)")
        scale = (np.median(net.rest_lengths) / net.rest_lengths) ** 2
        for name, value in (("stiffness", stiffness), ("damping", damping)):
            v = np.asarray(value, dtype=np.float64)
            if v.ndim == 0:
                v = float(v) * scale
            if v.shape != (len(net.units),) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ParameterError(f"{name}: need a finite number >= 0 or one per unit ({len(net.units)})")
            setattr(net, name, v.copy())
        m = density * rest.volume() / net.n_nodes if mass is None else mass
        mv = np.broadcast_to(np.asarray(m, dtype=np.float64), (net.n_nodes,)).copy()
        if not np.all(np.isfinite(mv)) or np.any(mv <= 0):
            raise ParameterError("mass: need finite masses > 0 (t)")
        net.mass = mv
        self._volume_rule = rest.volume_rule()      # the lattice's tables, kept: every frame's solid shares them
        self.target_volume = rest.volume() if keep_volume else None
        self.nesting = Nesting(self.muscle, common) if (nested and self.muscle is not None) else None
        self.tessellation = BoundaryTessellation(rest, resolution)
        self.monitor = FoldMonitor(rest) if check_folds else None
        w = self.fit.sample_parameters[:, 2]
        self.origin = w == 0.0
        self.insertion = w == 1.0
        self._held = np.zeros(self.fit.n_samples, dtype=bool)
        self._held_at = np.zeros((self.fit.n_samples, 3))
        if fix_origin:
            self.hold(self.origin)
        self._pull: tuple[FloatArray, int] | None = None
        self.frame_index = 0

    # ------------------------------------------------------------- controls
    def hold(self, sample_mask: ArrayLike, positions: ArrayLike | None = None) -> None:
        """Fix samples (where they are, or at ``positions``, one row per masked sample)."""
        m = np.asarray(sample_mask, dtype=bool).reshape(-1)
        self.network.fix(m, positions)
        self._held |= m
        self._held_at[m] = self.network.sample_points()[m]

    def release(self, sample_mask: ArrayLike) -> None:
        """Free held samples."""
        m = np.asarray(sample_mask, dtype=bool).reshape(-1)
        self.network.release(m)
        self._held &= ~m

    def pull_insertion(self, distance_mm: float, *, steps: int = 1, direction: ArrayLike | None = None) -> None:
        """Drive the insertion face (w = 1) by ``distance_mm`` over the next ``steps`` frames, then hold it there.

        The default direction is the root's line of action (origin to insertion face centroids), so a
        positive distance lengthens the muscle.
        """
        steps = int(steps)
        if steps < 1:
            raise ParameterError(f"steps: got {steps}; need >= 1")
        d = line_of_action([self.current_solid]) if direction is None else np.asarray(direction, dtype=np.float64)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or not np.linalg.norm(d) > 0:
            raise ParameterError("direction: need a finite, non-zero 3-vector")
        d = d / np.linalg.norm(d)
        if not np.isfinite(distance_mm):
            raise ParameterError(f"distance: got {distance_mm}; need a finite distance (mm)")
        self.hold(self.insertion)
        self._pull = (float(distance_mm) * d / steps, steps)

    def apply_force(self, sample_mask: ArrayLike, force: ArrayLike) -> None:
        """Set an external force (N) on the nodes of the masked samples (replacing what was there)."""
        m = np.asarray(sample_mask, dtype=bool).reshape(-1)
        f = np.asarray(force, dtype=np.float64)
        if not np.all(np.isfinite(f)):
            raise ParameterError("force: need finite components (N)")
        nodes = np.unique(self.network.node_of_sample(np.flatnonzero(m)))
        self.network.external[nodes] = f

    def move_samples(self, indices, positions: ArrayLike) -> None:
        """Direct manipulation: hold samples at new positions (every coincident axis copy with them)."""
        idx = np.atleast_1d(np.asarray(indices))
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if not np.all(np.isfinite(pos)):
            raise ShapeError("positions: need finite coordinates (mm)", code="SAMPLE_NOT_FINITE")
        mask = np.zeros(self.fit.n_samples, dtype=bool)
        target = np.zeros((self.fit.n_samples, 3))
        for i, p in zip(idx, pos, strict=True):
            copies = self.fit.coincident(int(i))
            mask[copies] = True
            target[copies] = p
        self.hold(mask, target[mask])

    @property
    def current_solid(self) -> BSplineSolid:
        """The root solid through the network's current samples."""
        return self.fit.solid(self.network.sample_points())

    # ---------------------------------------------------------------- frames
    def step(self) -> Frame:
        """Advance one frame (see the module notes) and return it."""
        t: dict[str, float] = {}
        clock = time.perf_counter()

        def lap(name: str) -> None:
            nonlocal clock
            now = time.perf_counter()
            t[name] = (now - clock) * 1e3
            clock = now

        net = self.network
        if self._pull is not None:
            delta, left = self._pull
            m = self.insertion & self._held
            self.hold(m, self._held_at[m] + delta)
            self._pull = (delta, left - 1) if left > 1 else None
        net.step(self.dt)
        lap("network")
        if self.target_volume is not None:
            net.project_volume(self.target_volume)
        lap("volume")
        samples = net.sample_points()
        root = self.fit.solid(samples)
        lap("refit")
        solids = {self.solid_id: root}
        if self.nesting is not None:
            solids = self.nesting.update(solids)
        lap("nested")
        positions = self.tessellation.retessellate(root.control_points).copy()
        lap("tessellation")
        folds = self.monitor.check(root) if self.monitor is not None else None
        lap("folds")
        volume = abs(self._volume_rule.volume(root.control_points))
        target = self.target_volume if self.target_volume is not None else self.rest.volume()
        drift = (float(np.linalg.norm(samples[self._held] - self._held_at[self._held], axis=1).max())
                 if self._held.any() else 0.0)
        self.frame_index += 1
        return Frame(self.frame_index, net.time, solids, positions, volume, abs(volume - target) / target, drift,
                     folds, t)

    def run(self, steps: int, *, progress=False, callback=None) -> list[Frame]:
        """Run ``steps`` frames; ``callback(frame)`` after each, ``progress`` (True or a callable) reports."""
        steps = int(steps)
        if steps < 1:
            raise ParameterError(f"steps: got {steps}; need at least 1")
        tick = progress_printer(progress, steps, "frame")
        frames = []
        for n in range(steps):
            frames.append(self.step())
            if callback is not None:
                callback(frames[-1])
            tick(n)
        return frames
