"""Exception hierarchy of Myosolid.

Every error the library raises on purpose derives from :class:`MyosolidError`, a
``ValueError`` subclass, so callers can catch one root and still tell kinds apart.
Each error carries a stable ``code`` (an UPPER_SNAKE string that is never renamed
or reused) so that programs and CI pipelines can react to it without parsing text.
"""

from __future__ import annotations

__all__ = [
    "MyosolidError",
    "KnotError",
    "ShapeError",
    "ParameterError",
    "TopologyError",
    "ReconstructionError",
]


class MyosolidError(ValueError):
    """Root of all Myosolid errors.

    Parameters
    ----------
    message : str
        Plain-language description: what was got and what was needed.
    code : str, optional
        Stable machine-readable code; defaults to the class's ``default_code``.
    """

    default_code = "MYOSOLID_ERROR"

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        self.code = code or self.default_code


class KnotError(MyosolidError):
    """A knot vector is too short, decreasing, or has too high a multiplicity."""

    default_code = "KNOT_INVALID"


class ShapeError(MyosolidError):
    """An array has the wrong shape, dtype, or holds non-finite values."""

    default_code = "SHAPE_INVALID"


class ParameterError(MyosolidError):
    """A parameter (degree, resolution, option string, range) is out of its domain."""

    default_code = "PARAMETER_INVALID"


class TopologyError(MyosolidError):
    """A lattice does not have the structure its topology declares."""

    default_code = "TOPOLOGY_INVALID"


class ReconstructionError(MyosolidError):
    """Data cannot be reconstructed as asked (the code says why: a mesh not closed, a multi-loop level, ...)."""

    default_code = "RECONSTRUCT_FAILED"
