"""Numerical tolerances, in one documented, immutable place.

Functions that need a tolerance take a :class:`Tolerances` argument (keyword-only,
defaulting to :data:`DEFAULT_TOLERANCES`); there is no module-level mutable state.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Tolerances", "DEFAULT_TOLERANCES"]


@dataclass(frozen=True)
class Tolerances:
    """Tolerances used by the engine.

    Attributes
    ----------
    knot : float
        Two normalised knots closer than this are the same knot (multiplicity).
    collapse : float
        Relative size (of the largest extent of the lattice's bounding box) under
        which the control points of one axis ring count as one point (collapsed
        axis; Euclidean distances, see ``_solid.axis_spread``).
    transfer : float
        Largest residual accepted when expressing one spline space exactly in a
        refined one (knot insertion, degree elevation, sub-volume extraction).
    parameter : float
        How far outside [0, 1] an open direction's parameter may stray by rounding
        before it is an error (it is clipped); spec ``#parameters``.
    inversion : float
        Distance (mm) within which inversion (x to (u, v, w)) and nesting must
        recover a point.
    planar : float
        Relative spread (of a row of samples' extent) along a normal under which the row counts as one
        plane section (``Fit.untangle_sections``).
    """

    knot: float = 1e-12
    collapse: float = 1e-9
    transfer: float = 1e-9
    parameter: float = 1e-12
    inversion: float = 1e-10
    planar: float = 1e-9


DEFAULT_TOLERANCES = Tolerances()
