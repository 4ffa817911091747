"""Comparing files rebuilt on another machine: the same up to floating-point rounding.

Reconstruction sums and solves in floating point, so another CPU or another build of the numerical
libraries may change the last bits of the numbers it writes (and the Newton inversion of a nested solid,
stopping at its tolerance, by up to about 1e-8 in a parameter). A rebuild is the same as the committed
files when everything but the numbers is byte-identical, integers included, and every other number is
within ``rel`` of it (two float32 steps, 2.5e-7; or ``abs_`` near zero): text files (JSON, usda,
Markdown) number by number, glTF binary buffers accessor by accessor (integers exactly), USD crate files
through their text form. A number inside a word ("link1", "marginal_2_1", a checksum) is text.
Identical bytes pass at once.
"""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np

# a number standing alone (not inside a word such as "link1", "marginal_2_1" or a hex checksum)
_NUMBER = re.compile(rb"(?<![A-Za-z0-9_.])-?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?(?![A-Za-z0-9_])")
REL, ABS = 2.5e-7, 1e-7   # two float32 steps (GLB buffers), or 1e-7 near zero


def numbers_differ(a: bytes, b: bytes, rel: float = REL, abs_: float = ABS) -> str | None:
    """None when ``a`` and ``b`` differ only in numbers within tolerance, else what differs first."""
    pa, pb = _NUMBER.split(a), _NUMBER.split(b)
    if pa != pb:
        i = next((i for i, (x, y) in enumerate(zip(pa, pb, strict=False)) if x != y), min(len(pa), len(pb)))
        return f"text differs near {(pa[i] if i < len(pa) else b'')[:80]!r}"
    ta, tb = _NUMBER.findall(a), _NUMBER.findall(b)
    for i, (x, y) in enumerate(zip(ta, tb, strict=True)):   # integers (counts, shapes, offsets) exactly
        if _is_int(x) and _is_int(y) and x != y:             # (USD's text prints 1.0 as 1: mixed is a float)
            return f"number {i}: {x!r} against {y!r}"
    na, nb = np.array([float(x) for x in ta]), np.array([float(x) for x in tb])
    bad = _apart(na, nb, rel, abs_)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        return f"number {i}: {na[i]!r} against {nb[i]!r}"
    return None


def _is_int(token: bytes) -> bool:
    return not any(c in token for c in b".eE")


def _apart(xa: np.ndarray, xb: np.ndarray, rel: float, abs_: float) -> np.ndarray:
    """Where two arrays differ by more than rounding (NaN never matches; equal infinities do)."""
    with np.errstate(invalid="ignore"):
        close = np.isfinite(xa) & np.isfinite(xb) & (
            np.abs(xa - xb) <= np.maximum(abs_, rel * np.maximum(np.abs(xa), np.abs(xb))))
    return ~(close | (xa == xb))


def _glb(data: bytes):
    magic, _, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and length == len(data)
    chunks, at = {}, 12
    while at < len(data):
        n, kind = struct.unpack_from("<I4s", data, at)
        chunks[kind] = data[at + 8:at + 8 + n]
        at += 8 + n
    return chunks[b"JSON"], chunks.get(b"BIN\x00", b"")


_COMPONENT = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _glb_close(a: bytes, b: bytes, rel: float, abs_: float) -> str | None:
    ja, ba = _glb(a)
    jb, bb = _glb(b)
    why = numbers_differ(ja.rstrip(b" "), jb.rstrip(b" "), rel, abs_)   # the chunk's padding follows the digits
    if why or len(ba) != len(bb):
        return why or "binary chunks differ in length"
    gltf = json.loads(ja)
    covered = np.zeros(len(ba), dtype=bool)
    for acc in gltf.get("accessors", []):
        view = gltf["bufferViews"][acc["bufferView"]]
        dtype = np.dtype(_COMPONENT[acc["componentType"]])
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        n = acc["count"] * _WIDTH[acc["type"]]
        xa = np.frombuffer(ba, dtype, n, start).astype(np.float64)
        xb = np.frombuffer(bb, dtype, n, start).astype(np.float64)
        covered[start:start + n * dtype.itemsize] = True
        if dtype.kind != "f" and not np.array_equal(xa, xb):
            return f"accessor {acc.get('name', '')}: integers differ"
        if dtype.kind == "f" and np.any(_apart(xa, xb, rel, abs_)):
            return f"accessor {acc.get('name', '')}: numbers differ beyond rounding"
    raw_a, raw_b = np.frombuffer(ba, np.uint8), np.frombuffer(bb, np.uint8)
    if not np.array_equal(raw_a[~covered], raw_b[~covered]):
        return "bytes outside the accessors differ"
    return None


def _usd_text(path: Path) -> bytes:
    from pxr import Sdf
    return Sdf.Layer.OpenAsAnonymous(str(path)).ExportToString().encode()


def differs(committed: Path, rebuilt: Path, *, rel: float = REL, abs_: float = ABS, ignore=()) -> str | None:
    """Why ``rebuilt`` is not ``committed`` up to rounding (None when it is). ``ignore``: regular expressions
    (bytes) of spans left out of both, such as the checksums of files that may differ in their last bits."""
    a, b = committed.read_bytes(), rebuilt.read_bytes()
    if a == b:
        return None
    suffix = committed.suffix.lower()
    if suffix == ".glb":
        return _glb_close(a, b, rel, abs_)
    if suffix in (".usdc", ".usd"):
        a, b = _usd_text(committed), _usd_text(rebuilt)
    elif suffix not in (".json", ".usda", ".md", ".txt", ".csv"):
        return "binary files differ"
    for pattern in ignore:
        a, b = re.sub(pattern, b"", a), re.sub(pattern, b"", b)
    return numbers_differ(a, b, rel, abs_)
