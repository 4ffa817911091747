"""What every export shares: the formats, their file suffixes, the rule that matches them, and the result.

Below the exporters (``_simulators``, ``_export``) so that each can use it without importing the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ._errors import MyosolidError, ParameterError

__all__ = ["EXPORT_FORMATS", "SUFFIXES", "ExportResult", "check_suffix", "format_of"]

EXPORT_FORMATS = ("obj", "stl", "ply", "glb", "vtu", "msh", "inp", "feb", "osim", "mjcf", "exr", "usd",
                  "usd-tetmesh")
SUFFIXES = {"obj": (".obj",), "stl": (".stl",), "ply": (".ply",), "glb": (".glb",), "vtu": (".vtu",),
            "msh": (".msh",), "inp": (".inp",), "feb": (".feb",), "osim": (".osim",), "mjcf": (".xml", ".mjcf"),
            "exr": (".exr",), "usd": (".usda", ".usdc", ".usd"), "usd-tetmesh": (".usda", ".usdc", ".usd")}


@dataclass
class ExportResult:
    """What an export wrote: the file, lines for a person and the numbers behind them."""

    path: Path
    summary: list = field(default_factory=list)
    details: dict = field(default_factory=dict)

    def __fspath__(self) -> str:
        return str(self.path)


def check_suffix(fmt: str, path) -> None:
    """Refuse an output name whose suffix says another format than ``fmt`` (code ``EXPORT_SUFFIX_MISMATCH``)."""
    if fmt not in EXPORT_FORMATS:
        raise ParameterError(f"format: got {fmt!r}; need one of {', '.join(EXPORT_FORMATS)}")
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES[fmt]:
        others = [f for f, sx in SUFFIXES.items() if suffix in sx]
        hint = f" ({suffix} is {' or '.join(others)}: pass --to {others[0]})" if others else ""
        raise MyosolidError(f"{path}: --to {fmt} writes {' or '.join(SUFFIXES[fmt])}, not {suffix or 'no suffix'}"
                            f"{hint}", code="EXPORT_SUFFIX_MISMATCH")


def format_of(path, among) -> str:
    """The format (one of ``among``) that ``path``'s suffix names; ``EXPORT_SUFFIX_MISMATCH`` if none does."""
    suffix = Path(path).suffix.lower()
    for fmt in among:
        if suffix in SUFFIXES[fmt]:
            return fmt
    raise MyosolidError(f"{path}: this exporter writes {', '.join(s for f in among for s in SUFFIXES[f])}, not "
                        f"{suffix or 'no suffix'}", code="EXPORT_SUFFIX_MISMATCH")
