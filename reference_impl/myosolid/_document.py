"""The muscle document: data model, canonical JSON, load and save.

A document (``*.myosolid.json``) holds one muscle: metadata, provenance and one
or more solids with their samples and fibre groups, plus nesting links. This
module turns documents into :class:`Muscle` objects and back, canonically:
fixed key order, shortest round-trip floats, one control point per line, so
load -> save -> load is bit-exact and diffs stay small. Validation lives in
``_validate.py``; loading runs it and raises :class:`DocumentError` on errors.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._atomic import atomic_write_text
from ._errors import MyosolidError
from ._solid import BSplineSolid
from ._typing import FloatArray
from ._validate import validate_document, validate_file
from ._version import __version__
from ._versions import BASE_VERSION, FORMAT_VERSION, LINKS_VERSION

__all__ = [
    "SolidRecord", "NestingLink", "CommonPointsLink", "Muscle", "DocumentError",
    "load", "save", "to_document", "from_document", "build_muscle", "document_error", "dumps", "canonical_order",
]



class DocumentError(MyosolidError):
    """A document failed validation; ``report`` holds every issue."""

    default_code = "DOCUMENT_INVALID"

    def __init__(self, message: str, report) -> None:
        first = next((i for i in report.issues if i.severity == "error"), None)
        super().__init__(message, code=first.code if first else self.default_code)
        self.report = report


@dataclass
class SolidRecord:
    """One solid of a document and what travels with it.

    Attributes
    ----------
    id : str
    solid : BSplineSolid
    name : str, optional
    fibre_group : str, optional
        Open vocabulary; ``marginal``, ``posterior``, ``anterior`` are defined for the soleus.
    sample_parameters : ndarray, shape (N, 3), optional
    sample_points : ndarray, shape (N, 3), optional
    fit_report, architecture_report, extras : dict, optional
    """

    id: str
    solid: BSplineSolid
    name: str | None = None
    fibre_group: str | None = None
    sample_parameters: FloatArray | None = None
    sample_points: FloatArray | None = None
    fit_report: dict | None = None
    architecture_report: dict | None = None
    extras: dict | None = None


@dataclass
class NestingLink:
    """A child solid stored in the (u, v, w) space of its parent.

    ``stores`` is ``"control_points"`` (parameters shaped like the child's lattice,
    (n_u, n_v, n_w, 3)) or ``"sample_points"`` (shape (N, 3), refitted after the
    parent deforms).
    """

    child: str
    parent: str
    stores: str
    parameters: FloatArray


@dataclass
class CommonPointsLink:
    """Two solids that share points (format 1.1 ``links``): ``a(a_parameters[i]) == b(b_parameters[i])``.

    In a branched muscle, the part that splits and each part starting there share the points of the
    latter's cap at the split; when one deforms, the other's shared samples follow (``_nesting.Nesting``).
    """

    a: str
    b: str
    a_parameters: FloatArray
    b_parameters: FloatArray


@dataclass
class Muscle:
    """A loaded muscle document.

    Attributes
    ----------
    solids : dict of str to SolidRecord
        In document order.
    nesting : list of NestingLink
    links : list of CommonPointsLink
        Solids joined at common points (format 1.1).
    muscle : dict
        ``name``, and optionally ``side``, ``species``, ``fma_id``, ``subject``.
    frame : dict
        ``description`` and optionally ``axes`` and ``handedness``.
    provenance : dict, optional
    """

    solids: dict[str, SolidRecord]
    muscle: dict[str, Any] = field(default_factory=lambda: {"name": "unnamed"})
    frame: dict[str, Any] = field(default_factory=lambda: {"description": "unspecified"})
    provenance: dict[str, Any] | None = None
    nesting: list[NestingLink] = field(default_factory=list)
    links: list[CommonPointsLink] = field(default_factory=list)
    units: str = "mm"
    generator: str = f"myosolid {__version__}"
    format_version: str = FORMAT_VERSION
    extensions_used: list[str] = field(default_factory=list)
    extensions_required: list[str] = field(default_factory=list)
    extras: dict | None = None

    def __getitem__(self, solid_id: str) -> BSplineSolid:
        return self.solids[solid_id].solid

    def licence(self) -> dict[str, str]:
        """The provenance's ``license`` and ``attribution`` (those present): what every derived file carries, so
        that a share-alike licence travels with an export."""
        prov = self.provenance or {}
        return {k: str(prov[k]) for k in ("license", "attribution") if prov.get(k)}

    def fibre_groups(self) -> dict[str, list[str]]:
        """Solid ids by fibre group (solids without a group are left out)."""
        out: dict[str, list[str]] = {}
        for rec in self.solids.values():
            if rec.fibre_group:
                out.setdefault(rec.fibre_group, []).append(rec.id)
        return out


# --------------------------------------------------------------------- arrays
def _array(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, dtype=np.float64)
    return {"shape": list(a.shape), "data": a.ravel().tolist()}


def _unarray(obj: dict) -> np.ndarray:
    return np.asarray(obj["data"], dtype=np.float64).reshape(obj["shape"])


# ------------------------------------------------------------- to/from dicts
def to_document(muscle: Muscle) -> dict:
    """The muscle as a plain JSON-ready dict: format 1.0, or 1.1 (which 1.1 readers need) with links."""
    version = LINKS_VERSION if muscle.links else BASE_VERSION
    doc: dict[str, Any] = {
        "format": "myosolid",
        "format_version": version,
        "min_reader_version": version,
        "generator": muscle.generator,
        "units": muscle.units,
        "frame": copy.deepcopy(muscle.frame),
        "muscle": copy.deepcopy(muscle.muscle),
    }
    if muscle.provenance is not None:
        doc["provenance"] = copy.deepcopy(muscle.provenance)
    solids = []
    for rec in muscle.solids.values():
        s = rec.solid
        entry: dict[str, Any] = {"id": rec.id}
        if rec.name:
            entry["name"] = rec.name
        entry["topology"] = s.topology
        entry["degree"] = list(s.degree)
        entry["periodic"] = list(s.periodic)
        entry["knots"] = {a: b.knots.tolist() for a, b in zip("uvw", s.bases, strict=True)}
        entry["control_points"] = _array(s.control_points)
        if rec.sample_parameters is not None:
            entry["samples"] = {"parameters": _array(rec.sample_parameters)}
            if rec.sample_points is not None:
                entry["samples"]["points"] = _array(rec.sample_points)
        entry["fibres"] = {"direction": "w"}
        if rec.fibre_group:
            entry["fibres"]["group"] = rec.fibre_group
        for key in ("fit_report", "architecture_report", "extras"):
            val = getattr(rec, key)
            if val is not None:
                entry[key] = copy.deepcopy(val)
        solids.append(canonical_order(entry, "solid"))
    doc["solids"] = solids
    if muscle.nesting:
        doc["nesting"] = [{"child": n.child, "parent": n.parent, "stores": n.stores,
                           "parameters": _array(n.parameters)} for n in muscle.nesting]
    if muscle.links:
        doc["links"] = [{"a": k.a, "b": k.b, "a_parameters": _array(k.a_parameters),
                         "b_parameters": _array(k.b_parameters)} for k in muscle.links]
    if muscle.extensions_used:
        doc["extensions_used"] = list(muscle.extensions_used)
    if muscle.extensions_required:
        doc["extensions_required"] = list(muscle.extensions_required)
    if muscle.extras is not None:
        doc["extras"] = copy.deepcopy(muscle.extras)
    return doc


def from_document(doc: dict, *, strict: bool = False) -> Muscle:
    """Validate, migrate and build a :class:`Muscle` from a parsed document (a dict, as ``json.load`` gives).

    Raises
    ------
    DocumentError
        If validation finds an error (or, with ``strict``, a warning), with the report.
    """
    report, migrated = validate_document(doc, strict=strict, return_document=True)
    if migrated is None or not report.valid:
        raise document_error("<document>", report, strict)
    return build_muscle(migrated)


def document_error(path, report, strict: bool = False) -> DocumentError:
    """The :class:`DocumentError` of a report that is not valid: counts and the first issue in the message."""
    first = next(i for i in report.issues if i.severity in (("error", "warning") if strict else ("error",)))
    return DocumentError(f"{path}: {report.counts['error']} errors, {report.counts['warning']} warnings; "
                         f"first: [{first.code}] {first.pointer or '/'}: {first.message}", report)


def build_muscle(doc: dict) -> Muscle:
    """Build a :class:`Muscle` from a document that validation accepted (and migrated); no checks here."""
    solids = {}
    for entry in doc["solids"]:
        k = entry["knots"]
        solid = BSplineSolid(entry["degree"], (k["u"], k["v"], k["w"]), _unarray(entry["control_points"]),
                             entry["periodic"], topology=entry["topology"])
        samples = entry.get("samples") or {}
        solids[entry["id"]] = SolidRecord(
            id=entry["id"], solid=solid, name=entry.get("name"),
            fibre_group=(entry.get("fibres") or {}).get("group"),
            sample_parameters=_unarray(samples["parameters"]) if "parameters" in samples else None,
            sample_points=_unarray(samples["points"]) if "points" in samples else None,
            fit_report=entry.get("fit_report"), architecture_report=entry.get("architecture_report"),
            extras=entry.get("extras"))
    nesting = [NestingLink(n["child"], n["parent"], n["stores"], _unarray(n["parameters"]))
               for n in doc.get("nesting", [])]
    links = [CommonPointsLink(k["a"], k["b"], _unarray(k["a_parameters"]), _unarray(k["b_parameters"]))
             for k in doc.get("links", [])]
    return Muscle(solids=solids, muscle=doc["muscle"], frame=doc["frame"], provenance=doc.get("provenance"),
                  nesting=nesting, links=links, units=doc["units"], generator=doc["generator"],
                  format_version=doc["format_version"], extensions_used=list(doc.get("extensions_used", [])),
                  extensions_required=list(doc.get("extensions_required", [])), extras=doc.get("extras"))


# ------------------------------------------------------------ canonical JSON
_KEY_ORDER = {
    "": ["format", "format_version", "min_reader_version", "generator", "units", "frame", "muscle", "provenance",
         "solids", "nesting", "links", "extensions_used", "extensions_required", "extras"],
    "frame": ["description", "axes", "handedness"],
    "axes": ["x", "y", "z"],
    "muscle": ["name", "side", "species", "fma_id", "subject"],
    "provenance": ["method", "sources", "license", "attribution", "references", "modelled", "notes"],
    "source": ["name", "kind", "url", "doi", "license", "sha256"],
    "solid": ["id", "name", "topology", "degree", "periodic", "knots", "control_points", "samples", "fibres",
              "fit_report", "architecture_report", "extras"],
    "knots": ["u", "v", "w"],
    "array": ["shape", "data"],
    "samples": ["parameters", "points"],
    "fibres": ["direction", "group"],
    "nesting": ["child", "parent", "stores", "parameters"],
    "link": ["a", "b", "a_parameters", "b_parameters"],
}


def _number(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            raise MyosolidError(f"cannot write the non-finite number {x!r}; the format allows finite numbers only",
                                code="JSON_NON_FINITE")
        return repr(x)
    raise TypeError(type(x))


def _is_scalar(x) -> bool:
    return x is None or isinstance(x, (bool, int, float, str))


def canonical_order(obj: dict, kind: str = "") -> dict:
    """``obj`` with its members in canonical order (spec ``#canonical``): the schema's order for ``kind``
    (``""`` the document, ``"solid"``, ``"frame"``, ...), then unknown members sorted. Shallow."""
    return {k: obj[k] for k in _ordered_keys(obj, kind)}


def _ordered_keys(obj: dict, kind: str) -> list:
    order = _KEY_ORDER.get(kind)
    if order is None:
        return sorted(obj)
    known = [k for k in order if k in obj]
    return known + sorted(k for k in obj if k not in order)


def _child_kind(kind: str, key: str) -> str:
    if kind == "" and key in ("frame", "muscle", "provenance"):
        return key
    if kind == "frame" and key == "axes":
        return "axes"
    if kind == "solid" and key in ("knots", "samples", "fibres"):
        return key
    if kind == "solid" and key == "control_points":
        return "array"
    if kind in ("samples",) or (kind == "nesting" and key == "parameters") or kind == "link":
        return "array"
    return "free"


def _write(x, kind: str, indent: int, out: list[str], row: int = 0) -> None:
    pad = "  " * indent
    if isinstance(x, dict):
        if not x:
            out.append("{}")
            return
        keys = _ordered_keys(x, kind) if kind != "free" else sorted(x)
        out.append("{\n")
        for n, k in enumerate(keys):
            out.append(f"{pad}  {json.dumps(k, ensure_ascii=False)}: ")
            v = x[k]
            if kind == "array" and k == "data":
                _write_data(v, x.get("shape", []), indent + 1, out)
            elif kind == "" and k == "solids":
                _write_list(v, "solid", indent + 1, out)
            elif kind == "" and k == "nesting":
                _write_list(v, "nesting", indent + 1, out)
            elif kind == "" and k == "links":
                _write_list(v, "link", indent + 1, out)
            elif kind == "provenance" and k == "sources":
                _write_list(v, "source", indent + 1, out)
            else:
                _write(v, _child_kind(kind, k), indent + 1, out)
            out.append(",\n" if n < len(keys) - 1 else "\n")
        out.append(f"{pad}}}")
    elif isinstance(x, list):
        if all(_is_scalar(i) for i in x):
            out.append("[" + ", ".join(_scalar(i) for i in x) + "]")
        else:
            _write_list(x, "free", indent, out)
    else:
        out.append(_scalar(x))


def _write_list(items: list, kind: str, indent: int, out: list[str]) -> None:
    pad = "  " * indent
    if not items:
        out.append("[]")
        return
    out.append("[\n")
    for n, it in enumerate(items):
        out.append(pad + "  ")
        _write(it, kind, indent + 1, out)
        out.append(",\n" if n < len(items) - 1 else "\n")
    out.append(pad + "]")


def _write_data(data: list, shape: list, indent: int, out: list[str]) -> None:
    """Flat numeric data, one row of the last dimension (one point) per line."""
    pad = "  " * indent
    width = shape[-1] if shape and isinstance(shape[-1], int) and shape[-1] > 0 else max(len(data), 1)
    if len(data) <= width:
        out.append("[" + ", ".join(_scalar(i) for i in data) + "]")
        return
    rows = [", ".join(_scalar(i) for i in data[r:r + width]) for r in range(0, len(data), width)]
    out.append("[\n" + ",\n".join(pad + "  " + r for r in rows) + "\n" + pad + "]")


def _scalar(x) -> str:
    if x is None:
        return "null"
    if isinstance(x, str):
        return json.dumps(x, ensure_ascii=False)
    return _number(x)


def dumps(doc: dict) -> str:
    """Canonical text of a document dict: fixed key order, shortest round-trip floats, LF, final newline."""
    out: list[str] = []
    _write(doc, "", 0, out)
    out.append("\n")
    return "".join(out)


# ------------------------------------------------------------------ load/save
def save(muscle: Muscle, path) -> Path:
    """Write a muscle document canonically and atomically (temporary file, then rename).

    Raises :class:`MyosolidError` (code JSON_NON_FINITE) before touching the
    destination if any number is NaN or infinite.
    """
    text = dumps(to_document(muscle))
    return atomic_write_text(path, text)


def load(path, *, strict: bool = False) -> Muscle:
    """Read, validate, migrate and build a muscle document.

    Raises
    ------
    DocumentError
        If validation finds an error (or, with ``strict``, a warning); its
        ``report`` lists every issue with codes and JSON Pointers.
    """
    report, doc = validate_file(path, strict=strict, return_document=True)
    if not report.valid:
        raise document_error(path, report, strict)
    return build_muscle(doc)
