"""The validator: layered checks of a muscle document, returning a report and never raising.

Layers, in order: read (bytes, size, JSON with duplicate keys and non-finite
numbers refused), version and extensions, JSON Schema (errors mapped onto
project codes), semantic checks the schema cannot express (knots, lattice,
collapsed axis, samples, det J certificate, fibre groups, ids, nesting), and the
strict profile (SHOULD-level rules). Every issue has a stable code, a severity,
a JSON Pointer, a message and structured arguments; repeats fold, and a cap on
the list never changes the counts.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TypedDict

import numpy as np

from ._basis import BSplineBasis
from ._codes import CODES, SEVERITIES
from ._errors import KnotError, MyosolidError, ParameterError
from ._solid import TOPOLOGY_PERIODIC, BSplineSolid, axis_spread, lattice_mismatch, sample_residual
from ._tolerances import DEFAULT_TOLERANCES
from ._versions import FORMAT_VERSION, SUPPORTED_EXTENSIONS, migrate, parse_version

__all__ = ["Issue", "Report", "validate_bytes", "validate_file", "validate_document", "schema_path",
           "KNOWN_FIBRE_GROUPS", "LIMITS", "CERTIFY_BUDGET", "CERTIFY_DOCUMENT_BUDGET", "certify_mode",
           "register_document_check"]

KNOWN_FIBRE_GROUPS = ("whole", "aponeurosis", "marginal", "posterior", "anterior")


class _Limits(TypedDict):
    """The reader's resource limits: counts and sizes are integers; ``coordinate_mm`` is a magnitude in mm."""

    document_bytes: int
    array_values: int
    depth: int
    number_digits: int
    list_items: int
    list_containers: int
    solids: int
    values: int
    coordinate_mm: float


LIMITS: _Limits = {"document_bytes": 256 * 1024 * 1024, "array_values": 50_000_000, "depth": 64,
                   "number_digits": 400, "list_items": 100_000, "list_containers": 1_000, "solids": 256,
                   "values": 3_000_000, "coordinate_mm": 1e9}
SAMPLE_RESIDUAL_RELATIVE = 1e-6   # of the control lattice's bounding-box diagonal (spec #samples)
CERTIFY_BUDGET = 6_000_000  # det J nodes the default validation may spend per solid
DOCUMENT_BUDGET_SOLIDS = 2  # and on all the solids of one document together, in solids' budgets
CERTIFY_DOCUMENT_BUDGET = DOCUMENT_BUDGET_SOLIDS * CERTIFY_BUDGET
SPDX_KNOWN = {
    "CC-BY-4.0", "CC-BY-SA-4.0", "CC-BY-SA-2.1-JP", "CC0-1.0", "CC-BY-3.0", "CC-BY-SA-3.0", "CC-BY-NC-4.0",
    "MIT", "BSD-3-Clause", "Apache-2.0", "ODbL-1.0", "PDDL-1.0", "LicenseRef-proprietary",
}
SPEC = f"spec/{FORMAT_VERSION}/format.md"
SPEC_URL = f"https://myosolid.org/spec/{FORMAT_VERSION}/format.md"   # where the spec is published


def schema_path(name: str = "document") -> Path:
    """Path of a bundled schema file of the current format (``document``, ``strict``, ``report`` or
    ``catalogue``); older documents are migrated before the schema sees them."""
    return Path(__file__).parent / "schemas" / FORMAT_VERSION / f"{name}.schema.json"


@cache
def _validators():
    import jsonschema
    from referencing import Registry, Resource

    schemas = {n: json.loads(schema_path(n).read_text()) for n in ("document", "strict", "report")}
    registry = Registry().with_resources(
        (s["$id"], Resource.from_contents(s)) for s in schemas.values())
    cls = jsonschema.validators.extend(jsonschema.Draft202012Validator, {"pattern": _ecma_pattern})
    out = {n: cls(s, registry=registry) for n, s in schemas.items()}
    # The published schema is open (a 1.x document may carry members 1.0 does not know). The reference checks a
    # closed copy so that it can say which members are unknown (SCHEMA_UNKNOWN_MEMBER, a warning): every object
    # schema listing `properties` and saying nothing about others gets `additionalProperties: false`.
    closed = _closed(schemas["document"])
    out["document"] = cls(closed, registry=registry.with_resource(closed["$id"], Resource.from_contents(closed)))
    return out


def _ecma_pattern(validator, pattern, instance, schema):
    """``pattern`` with ECMA-262 semantics, as JSON Schema says: ``$`` matches only at the end of the string
    (Python's ``$`` also matches before a final newline, which would let ``"block\\n"`` pass as an id)."""
    import jsonschema

    if not validator.is_type(instance, "string"):
        return
    ecma = _ECMA.get(pattern)
    if ecma is None:   # the schema's own patterns: anchors only, no `$` inside a character class
        ecma = _ECMA[pattern] = re.compile(re.sub(r"(?<!\\)\$", r"\\Z", pattern))
    if not ecma.search(instance):
        yield jsonschema.ValidationError(f"{instance!r} does not match {pattern!r}")


_ECMA: dict = {}


def _closed(node):
    """A copy of a schema in which object schemas with ``properties`` refuse other members (see _validators)."""
    if isinstance(node, list):
        return [_closed(x) for x in node]
    if not isinstance(node, dict):
        return node
    out = {k: _closed(v) for k, v in node.items()}
    if isinstance(node.get("properties"), dict) and "additionalProperties" not in node:
        out["additionalProperties"] = False
    return out


# ---------------------------------------------------------------------- report
@dataclass
class Issue:
    code: str
    severity: str
    pointer: str
    message: str
    args: dict
    count: int = 1
    spec: str = ""
    line: int | None = None

    def to_json(self) -> dict:
        out = {"code": self.code, "severity": self.severity, "pointer": self.pointer, "message": self.message,
               "args": self.args, "count": self.count, "spec": self.spec}
        if self.line is not None:
            out["line"] = self.line
        return out


@dataclass
class Report:
    path: str
    format_version: str | None = None
    issues: list[Issue] = field(default_factory=list)
    counts: dict = field(default_factory=lambda: {"error": 0, "warning": 0, "info": 0, "hint": 0})
    truncated: bool = False
    strict: bool = False

    @property
    def valid(self) -> bool:
        return self.counts["error"] == 0 and (not self.strict or self.counts["warning"] == 0)

    def codes(self) -> list[str]:
        return [i.code for i in self.issues]

    def to_json(self) -> dict:
        return {"path": self.path, "format_version": self.format_version, "valid": self.valid,
                "counts": dict(self.counts), "truncated": self.truncated,
                "issues": [i.to_json() for i in self.issues]}


class Collector:
    """The issues of one validation, folded by (code, pointer, message). Internal interface: the USD reader
    (``_usd``) and the document checks (``register_document_check``) add to it; reports come from
    :func:`finish_report`."""

    def __init__(self) -> None:
        self.items: dict[tuple, Issue] = {}

    def add(self, code: str, pointer: str = "", *, line: int | None = None, **args) -> None:
        c = CODES[code]
        try:  # ``line`` is both where the issue is and, for some templates, part of the message
            message = c.template.format(**({"line": line} if line is not None else {}), **args)
        except (KeyError, IndexError, ValueError):  # pragma: no cover - registry and callers kept in step
            message = c.template
        key = (code, pointer, message)
        if key in self.items:
            self.items[key].count += 1
            return
        safe = {k: _jsonable(v) for k, v in args.items()}
        self.items[key] = Issue(code, c.severity, pointer, message, safe, 1, f"{SPEC}#{c.anchor}", line)

    def has(self, prefix: str) -> bool:
        return any(i.pointer == prefix or i.pointer.startswith(prefix + "/") for i in self.items.values()
                   if i.severity == "error")


def _jsonable(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


def _escape(k: str) -> str:
    """One JSON Pointer reference token (RFC 6901): ``~`` as ``~0``, ``/`` as ``~1``."""
    return k.replace("~", "~0").replace("/", "~1")


def _pointer(parts: Iterable) -> str:
    return "".join("/" + _escape(str(p)) for p in parts)


# ------------------------------------------------------------------------ read
class _Duplicate(Exception):
    def __init__(self, key: str) -> None:
        self.key = key


class _NonFinite(Exception):
    def __init__(self, token: str) -> None:
        self.token = token


def _pairs(pairs):
    obj = {}
    for k, v in pairs:
        if k in obj:
            raise _Duplicate(k)
        obj[k] = v
    return obj


def _constant(token):
    raise _NonFinite(token)


def _float(text):
    x = float(text)
    if not math.isfinite(x):
        raise _NonFinite(text)
    return x


_BIG_EXPONENT = re.compile(rb"e\+?[0-9]{3}")  # searched in lower-cased text: a literal first byte is fast
_LONG_DIGITS = re.compile(rb"[0-9]{300}")      # a decimal that long can round to infinity without an exponent


class _TooLong(Exception):
    def __init__(self, digits: int) -> None:
        self.digits = digits


def _int(text: str):
    digits = len(text) - (text[0] == "-")
    if digits > LIMITS["number_digits"]:
        raise _TooLong(digits)
    if digits > 18:  # beyond int64: a JSON number is a double (and may overflow like one)
        return _float(text)
    return int(text)


def _float_checked(text: str):
    digits = sum(c.isdigit() for c in text)
    if digits > LIMITS["number_digits"]:
        raise _TooLong(digits)
    return _float(text)


_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')


def max_depth(data: bytes, limit: int) -> int:
    """Deepest nesting of arrays and objects in JSON bytes, brackets inside strings ignored, found before the
    parser sees the bytes: strings are blanked by one linear regular expression, then the brackets alone are
    counted (no recursion)."""
    if data.count(b"[") + data.count(b"{") <= limit:
        return 0
    a = np.frombuffer(_STRING.sub(b'""', data), np.uint8)
    where = np.flatnonzero((a == 91) | (a == 123) | (a == 93) | (a == 125))
    b = a[where]
    level = np.cumsum(np.where((b == 91) | (b == 123), 1, -1))
    return int(level.max()) if level.size else 0


def _check_tree(doc, col: Collector) -> bool:
    """Lists too long and lone surrogates, walked without recursion; numeric ``data`` arrays are left to the
    array checks. Returns False when the document cannot be read further."""
    ok = True
    stack = [(doc, "")]
    while stack:
        node, ptr = stack.pop()
        if isinstance(node, dict):
            for k, v in node.items():
                if not k.isascii() and not _unicode(k):
                    col.add("STRING_NOT_UNICODE", ptr, char=_lone(k))
                    ok = False
                if k == "data" and isinstance(v, list):
                    continue
                stack.append((v, f"{ptr}/{_escape(k)}"))
        elif isinstance(node, list):
            if len(node) > LIMITS["list_items"]:
                col.add("LIST_TOO_LONG", ptr, size=len(node), limit=LIMITS["list_items"])
                ok = False
                continue
            inner = [(v, f"{ptr}/{i}") for i, v in enumerate(node) if isinstance(v, (dict, list, str))]
            limit = LIMITS["list_containers"] if inner else LIMITS["list_items"]
            if ptr in ("/solids", "/nesting", "/links"):
                limit = LIMITS["solids"]
            if len(node) > limit:
                col.add("LIST_TOO_LONG", ptr, size=len(node), limit=limit)
                ok = False
                continue
            stack += inner
        elif isinstance(node, str) and not node.isascii() and not _unicode(node):
            col.add("STRING_NOT_UNICODE", ptr, char=_lone(node))
            ok = False
    return ok


def _unicode(s: str) -> bool:
    try:
        s.encode("utf-8")
        return True
    except UnicodeEncodeError:
        return False


def _lone(s: str) -> str:
    return next(f"U+{ord(c):04X}" for c in s if 0xD800 <= ord(c) <= 0xDFFF)


def parse_bytes(data: bytes, col: Collector):
    """The read phase (spec #reading, #limits): bytes to a JSON value, or None with the issue added to ``col``.
    Internal interface: every document parse goes through it, the JSON held in USD attributes included."""
    if len(data) > LIMITS["document_bytes"]:
        col.add("DOCUMENT_TOO_LARGE", size=len(data), limit=LIMITS["document_bytes"])
        return None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        col.add("JSON_PARSE_ERROR", reason=f"not UTF-8 ({exc.reason})", line=line,
                column=exc.start - data.rfind(b"\n", 0, exc.start))
        return None
    values = data.count(b",") + data.count(b":")   # every value but the first of a container follows one
    if values > LIMITS["values"]:
        col.add("DOCUMENT_TOO_LARGE", size=f"about {values} values", limit=f"{LIMITS['values']} values")
        return None
    depth = max_depth(data, LIMITS["depth"])
    if depth > LIMITS["depth"]:
        col.add("DOCUMENT_TOO_DEEP", depth=depth, limit=LIMITS["depth"])
        return None
    # Only a number with a three-digit exponent or 300 digits can overflow to infinity: the per-number hook
    # that catches it runs only when the raw text has one (it costs as much as the parse itself).
    lower = data.lower()
    parse_float = _float_checked if _BIG_EXPONENT.search(lower) or _LONG_DIGITS.search(data) else None
    try:
        doc = json.loads(text, object_pairs_hook=_pairs, parse_constant=_constant, parse_int=_int,
                         parse_float=parse_float)
    except _TooLong as exc:
        col.add("NUMBER_TOO_LONG", digits=exc.digits, limit=LIMITS["number_digits"])
        return None
    except _Duplicate as exc:
        col.add("JSON_DUPLICATE_KEY", key=exc.key)
        return None
    except _NonFinite as exc:
        col.add("JSON_NON_FINITE", token=exc.token)
        return None
    except json.JSONDecodeError as exc:
        col.add("JSON_PARSE_ERROR", reason=exc.msg, line=exc.lineno, column=exc.colno)
        return None
    except RecursionError:
        col.add("JSON_PARSE_ERROR", reason="nested too deeply", line=1, column=1)
        return None
    if not isinstance(doc, dict):
        col.add("JSON_NOT_OBJECT", got=type(doc).__name__)
        return None
    if not _check_tree(doc, col):
        return None
    return doc


# --------------------------------------------------------------------- version


def _check_version(doc: dict, col: Collector) -> bool:
    """Returns False when the document cannot be read further (unknown format or major version)."""
    if doc.get("format") != "myosolid":
        col.add("FORMAT_UNKNOWN", "/format" if "format" in doc else "", got=doc.get("format"))
        return False
    mine = parse_version(FORMAT_VERSION)
    assert mine is not None  # FORMAT_VERSION is a valid "MAJOR.MINOR"
    v = parse_version(doc.get("format_version"))
    if v is None:
        col.add("VERSION_INVALID", "/format_version" if "format_version" in doc else "", member="format_version",
                got=doc.get("format_version"))
        return False
    if v[0] != mine[0]:
        col.add("VERSION_MAJOR_UNSUPPORTED", "/format_version", got=doc["format_version"], major=v[0],
                supported=FORMAT_VERSION)
        return False
    if v > mine:
        col.add("VERSION_MINOR_NEWER", "/format_version", got=doc["format_version"], supported=FORMAT_VERSION)
    if "min_reader_version" in doc:
        m = parse_version(doc["min_reader_version"])
        if m is None:
            col.add("VERSION_INVALID", "/min_reader_version", member="min_reader_version",
                    got=doc["min_reader_version"])
        elif m > mine:
            col.add("MIN_READER_VERSION_UNMET", "/min_reader_version", needed=doc["min_reader_version"],
                    supported=FORMAT_VERSION)
            return False
    if "links" in doc and (v < (1, 1) or (parse_version(doc.get("min_reader_version")) or (0, 0)) < (1, 1)):
        col.add("LINKS_VERSION", "/links", got=doc["format_version"], min=doc.get("min_reader_version"))
    used = doc.get("extensions_used", [])
    required = doc.get("extensions_required", [])
    ok = True
    if isinstance(required, list):
        for i, name in enumerate(required):
            if not isinstance(name, str):
                continue
            if isinstance(used, list) and name not in used:
                col.add("EXTENSION_REQUIRED_NOT_USED", f"/extensions_required/{i}", name=name)
            if name not in SUPPORTED_EXTENSIONS:
                col.add("EXTENSION_REQUIRED_UNKNOWN", f"/extensions_required/{i}", name=name)
                ok = False
    if isinstance(used, list):
        for i, name in enumerate(used):
            if isinstance(name, str) and name not in SUPPORTED_EXTENSIONS and name not in (required or []):
                col.add("EXTENSION_USED_UNKNOWN", f"/extensions_used/{i}", name=name)
    return ok


# ---------------------------------------------------------------------- schema


def _stub_arrays(doc: dict, col: Collector) -> dict:
    """A shallow copy with the large numeric ``data`` arrays checked natively and replaced by []."""
    out = dict(doc)

    def check(arr, ptr):
        if not (isinstance(arr, dict) and isinstance(arr.get("data"), list)):
            return arr
        data = arr["data"]
        if not set(map(type, data)) <= {int, float}:
            bad = [i for i, x in enumerate(data) if type(x) not in (int, float)]
            for _ in bad:
                col.add("SCHEMA_TYPE", f"{ptr}/data/{bad[0]}", got=type(data[bad[0]]).__name__, need="a number")
        stub = dict(arr)
        stub["data"] = []
        return stub

    if isinstance(doc.get("solids"), list):
        solids = []
        for i, s in enumerate(doc["solids"]):
            if isinstance(s, dict):
                s = dict(s)
                if "control_points" in s:
                    s["control_points"] = check(s["control_points"], f"/solids/{i}/control_points")
                if isinstance(s.get("samples"), dict):
                    smp = dict(s["samples"])
                    for key in ("parameters", "points"):
                        if key in smp:
                            smp[key] = check(smp[key], f"/solids/{i}/samples/{key}")
                    s["samples"] = smp
            solids.append(s)
        out["solids"] = solids
    if isinstance(doc.get("nesting"), list):
        out["nesting"] = [dict(n, parameters=check(n["parameters"], f"/nesting/{i}/parameters"))
                          if isinstance(n, dict) and "parameters" in n else n for i, n in enumerate(doc["nesting"])]
    if isinstance(doc.get("links"), list):
        out["links"] = [dict(k, **{key: check(k[key], f"/links/{i}/{key}") for key in ("a_parameters", "b_parameters")
                                   if key in k}) if isinstance(k, dict) else k for i, k in enumerate(doc["links"])]
    return out


def _describe(x) -> str:
    s = json.dumps(x) if not isinstance(x, (dict, list)) else type(x).__name__
    return s if len(s) <= 60 else s[:57] + "..."


def _integers(doc: dict) -> dict:
    """The document with the schema's integers (degrees, array shapes) as ints: JSON Schema counts ``2.0`` as an
    integer, so a reader must too (#reading). Copies only what it changes; the input is never mutated."""
    def ints(x):
        return [int(v) if isinstance(v, float) and v.is_integer() else v for v in x] if isinstance(x, list) else x

    def arr(a):
        return dict(a, shape=ints(a["shape"])) if isinstance(a, dict) and "shape" in a else a

    out = dict(doc)
    solids = []
    for s in doc.get("solids", []):
        if isinstance(s, dict):
            s = dict(s)
            if "degree" in s:
                s["degree"] = ints(s["degree"])
            if "control_points" in s:
                s["control_points"] = arr(s["control_points"])
            if isinstance(s.get("samples"), dict):
                s["samples"] = {k: arr(v) for k, v in s["samples"].items()}
        solids.append(s)
    if isinstance(doc.get("solids"), list):
        out["solids"] = solids
    if isinstance(doc.get("nesting"), list):
        out["nesting"] = [dict(n, parameters=arr(n.get("parameters"))) if isinstance(n, dict) else n
                          for n in doc["nesting"]]
    if isinstance(doc.get("links"), list):
        out["links"] = [dict(k, a_parameters=arr(k.get("a_parameters")), b_parameters=arr(k.get("b_parameters")))
                        if isinstance(k, dict) else k for k in doc["links"]]
    return out


def _check_schema(doc: dict, col: Collector, *, newer_minor: bool) -> None:
    validator = _validators()["document"]
    stub = _stub_arrays(doc, col)
    for err in validator.iter_errors(stub):
        _map_schema_error(err, col, newer_minor=newer_minor)


_TYPE_NAMES = {"object": "an object", "array": "an array", "string": "a string", "number": "a number",
               "integer": "an integer", "boolean": "true or false", "null": "null"}


def _map_schema_error(err, col: Collector, *, newer_minor: bool, strict: bool = False) -> None:
    ptr = _pointer(err.absolute_path)
    kind = err.validator
    if strict:
        if kind == "required":
            for m in err.validator_value:
                if isinstance(err.instance, dict) and m not in err.instance:
                    col.add("STRICT_MISSING", ptr, member=m, why="the strict profile (catalogue entries) needs it")
        return
    if kind == "required":
        for m in err.validator_value:
            if isinstance(err.instance, dict) and m not in err.instance:
                col.add("SCHEMA_REQUIRED_MISSING", ptr, member=m)
    elif kind in ("additionalProperties", "unevaluatedProperties"):
        if newer_minor:
            return
        allowed = set((err.schema.get("properties") or {}).keys())
        for m in sorted(k for k in err.instance if k not in allowed):
            col.add("SCHEMA_UNKNOWN_MEMBER", f"{ptr}/{m}", member=m)
    elif kind == "type":
        need = err.validator_value
        types: list[str] = need if isinstance(need, list) else [need]
        col.add("SCHEMA_TYPE", ptr, got=_describe(err.instance), need=" or ".join(_TYPE_NAMES.get(t, t) for t in types))
    elif kind == "enum":
        col.add("SCHEMA_ENUM", ptr, got=_describe(err.instance), choices=", ".join(map(str, err.validator_value)))
    elif kind == "const":
        col.add("SCHEMA_CONST", ptr, got=_describe(err.instance), need=json.dumps(err.validator_value))
    elif kind == "pattern":
        col.add("SCHEMA_PATTERN", ptr, got=_describe(err.instance), pattern=err.validator_value)
    elif kind in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
        sym = {"minimum": ">=", "maximum": "<=", "exclusiveMinimum": ">", "exclusiveMaximum": "<"}[kind]
        col.add("SCHEMA_RANGE", ptr, got=_describe(err.instance), need=f"a number {sym} {err.validator_value}")
    elif kind in ("minItems", "maxItems", "minLength", "maxLength"):
        sym = ">=" if kind.startswith("min") else "<="
        col.add("SCHEMA_LENGTH", ptr, got=len(err.instance), need=f"{sym} {err.validator_value}")
    elif kind == "uniqueItems":
        col.add("SCHEMA_UNIQUE", ptr)
    else:
        col.add("SCHEMA_OTHER", ptr, reason=err.message)


# -------------------------------------------------------------------- semantic
def _coordinates_ok(points, ptr: str, col: Collector) -> bool:
    """Coordinates (mm) within the limit: beyond it (1,000 km) geometry overflows float64 on the way to a volume."""
    big = np.flatnonzero(np.abs(points.ravel()) > LIMITS["coordinate_mm"])
    if big.size:
        col.add("COORDINATE_TOO_LARGE", f"{ptr}/data/{int(big[0])}", value=float(points.ravel()[big[0]]),
                count=int(big.size), limit=LIMITS["coordinate_mm"])
        return False
    return True


def _array_ok(arr: dict, ptr: str, col: Collector, need_ndim: int | None = None, need_last: int | None = None):
    """Checks shape against data before allocating; returns the ndarray or None."""
    shape, data = arr["shape"], arr["data"]
    size = math.prod(shape)
    if size > LIMITS["array_values"]:
        col.add("ARRAY_TOO_LARGE", f"{ptr}/shape", shape=shape, size=size, limit=LIMITS["array_values"])
        return None
    if len(data) != size:
        col.add("ARRAY_DATA_LENGTH", f"{ptr}/data", shape=shape, need=size, got=len(data))
        return None
    if need_ndim is not None and (len(shape) != need_ndim or (need_last is not None and shape[-1] != need_last)):
        need = "[" + ", ".join(["n"] * (need_ndim - 1) + [str(need_last)]) + "]"
        col.add("ARRAY_SHAPE", f"{ptr}/shape", got=shape, need=need)
        return None
    out = np.asarray(data, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(out))
    if bad.size:   # JSON cannot hold them, but a document built in memory or from USD can
        col.add("JSON_NON_FINITE", f"{ptr}/data/{int(bad[0])}", token=repr(float(out[bad[0]])))
        return None
    return out.reshape(shape)


def _check_solid(i: int, s: dict, col: Collector, certify: str, spent: list[int]):
    ptr = f"/solids/{i}"
    cp = _array_ok(s["control_points"], f"{ptr}/control_points", col, 4, 3)
    if cp is not None and not _coordinates_ok(cp, f"{ptr}/control_points", col):
        cp = None
    topo, per = s["topology"], s["periodic"]
    need = list(TOPOLOGY_PERIODIC[topo])
    if per != need:
        col.add("TOPOLOGY_PERIODIC", f"{ptr}/periodic", topology=topo, need=need, got=per)
        return None
    bases = []
    for a, axis in enumerate("uvw"):
        try:
            bases.append(BSplineBasis(s["degree"][a], s["knots"][axis], per[a], axis=axis))
        except KnotError as exc:
            if exc.code == "KNOT_NOT_FINITE":   # JSON cannot hold one, a document built in memory can
                bad = int(np.flatnonzero(~np.isfinite(np.asarray(s["knots"][axis], dtype=float)))[0])
                col.add("JSON_NON_FINITE", f"{ptr}/knots/{axis}/{bad}", token=repr(float(s["knots"][axis][bad])))
                continue
            code = exc.code if exc.code in CODES and CODES[exc.code].phase == "semantic" else "KNOT_COUNT"
            col.add(code, f"{ptr}/knots/{axis}", message=str(exc))
        except MyosolidError as exc:
            col.add("KNOT_COUNT", f"{ptr}/knots/{axis}", message=str(exc))
    if len(bases) < 3 or cp is None:
        return None
    wrong = lattice_mismatch(bases, cp.shape)
    if wrong is not None:
        col.add("LATTICE_SHAPE", f"{ptr}/control_points/shape", message=wrong[1])
        return None
    if topo == "cylinder":
        if not bases[0].clamped_start:
            col.add("AXIS_NOT_CLAMPED", f"{ptr}/knots/u")
            return None
        split = _axis_split(cp)
        if split is not None:
            col.add("AXIS_NOT_COLLAPSED", f"{ptr}/control_points", k=split[0], spread=split[1])
            return None
    solid = BSplineSolid.from_bases(bases, cp, topo)
    _check_samples(ptr, s, solid, col)
    _check_jacobian(ptr, solid, col, certify, spent)
    group = (s.get("fibres") or {}).get("group")
    if group is not None and group not in KNOWN_FIBRE_GROUPS:
        col.add("FIBRE_GROUP_UNKNOWN", f"{ptr}/fibres/group", group=group, known=", ".join(KNOWN_FIBRE_GROUPS))
    return solid


def _axis_split(lattice) -> tuple[int, float, float] | None:
    """The collapse rule of spec ``#collapsed-axis`` on anything shaped like a lattice ``(n_u, n_v, n_w, 3)``:
    control points, or points stored one per control point (``#axis-samples``, ``#nesting``). ``None`` when
    the ``u = 0`` layer is one point per ``w`` index; otherwise ``(k, spread, relative)`` for the ``w`` index
    that spreads most (the first of equals), its spread in mm and that over the lattice's largest extent."""
    spread, scale = axis_spread(lattice)
    k = int(np.argmax(spread))
    if spread[k] > DEFAULT_TOLERANCES.collapse * scale:
        return k, float(spread[k]), float(spread[k]) / scale
    return None


def _check_samples(ptr: str, s: dict, solid, col: Collector) -> None:
    samples = s.get("samples")
    if not samples:
        return
    params = _array_ok(samples["parameters"], f"{ptr}/samples/parameters", col, 2, 3)
    if params is None:
        return
    if params.shape[0] != solid.n_control_points:
        col.add("SAMPLES_COUNT", f"{ptr}/samples/parameters/shape", got=params.shape[0],
                need=solid.n_control_points)
    bad = np.flatnonzero(np.any((params < 0.0) | (params > 1.0), axis=1))
    if bad.size:
        col.add("SAMPLE_OUT_OF_DOMAIN", f"{ptr}/samples/parameters/data/{3 * int(bad[0])}", count=int(bad.size),
                first=int(bad[0]), value=params[bad[0]].tolist())
        return
    if "points" in samples:
        pts = _array_ok(samples["points"], f"{ptr}/samples/points", col, 2, 3)
        if pts is None or not _coordinates_ok(pts, f"{ptr}/samples/points", col):
            return
        if pts.shape[0] != params.shape[0]:
            col.add("SAMPLES_POINTS_COUNT", f"{ptr}/samples/points/shape", points=pts.shape[0],
                    params=params.shape[0])
            return
        if solid.topology == "cylinder" and pts.shape[0] == solid.n_control_points:
            # one point per control point, C order: rows (0, j, k) of the lattice are the axis, one point per k
            split = _axis_split(pts.reshape(*solid.shape, 3))
            if split is not None:
                col.add("SAMPLES_AXIS_SPLIT", f"{ptr}/samples/points", n_v=solid.shape[1], k=split[0],
                        spread=split[1], relative=split[2])
        res, relative = sample_residual(solid, params, pts)
        if relative > SAMPLE_RESIDUAL_RELATIVE:
            col.add("SAMPLE_RESIDUAL", f"{ptr}/samples/points", residual=res, relative=relative)


def certify_mode(mode) -> tuple[str, int]:
    """``(how, nodes a solid)`` of a ``certify`` argument: ``auto`` (the default budget), ``auto:N`` (N nodes a
    solid, a whole number in ASCII digits; ``auto:0`` samples every solid), ``all`` or ``none``; a document may spend
    ``DOCUMENT_BUDGET_SOLIDS`` solids' budgets. Raises ``ParameterError`` (before any work) for anything else."""
    if mode in ("auto", "all", "none"):
        return mode, CERTIFY_BUDGET
    if isinstance(mode, str) and mode.startswith("auto:"):
        n = mode[5:]
        if n.isascii() and n.isdigit():
            return "auto", int(n)
    raise ParameterError(f"certify: got {mode!r}; need auto, all, none or auto:N (N a whole number of nodes)")


def _check_jacobian(ptr: str, solid, col: Collector, certify: str, spent: list[int]) -> None:
    """Certify det J within the budget (per solid, and per document: ``spent`` holds the nodes used so far)."""
    nodes = int(np.prod([b.n_spans * 3 * b.degree for b in solid.bases]))
    certify, budget = certify_mode(certify)
    left = DOCUMENT_BUDGET_SOLIDS * budget - spent[0]
    if certify == "all" or (certify == "auto" and nodes <= min(budget, left)):
        spent[0] += nodes
        cert = solid.jacobian_certificate()
        where = [round(x, 6) for x in cert.where]
        if cert.status == "negative":
            col.add("JACOBIAN_NEGATIVE", f"{ptr}/control_points", volume=solid.signed_volume())
        elif cert.status == "folded":
            col.add("JACOBIAN_FOLDED", f"{ptr}/control_points", value=cert.min_sampled, where=where)
        elif cert.status == "undecided":
            col.add("JACOBIAN_UNDECIDED", f"{ptr}/control_points", bound=cert.lower_bound, value=cert.min_sampled,
                    where=where)
        return
    if certify == "none":
        return
    # Over budget: sample det J (folds are still found where they show) and say it was not proven.
    grids = [(np.arange(2 * b.n_spans) + 0.5) / (2 * b.n_spans) for b in solid.bases]
    J = solid.jacobian_grid(*grids)
    det = np.einsum("...i,...i->...", J[..., 0], np.cross(J[..., 1], J[..., 2]))
    vol = solid.signed_volume()
    rel = det / (abs(vol) or 1.0)
    idx = np.unravel_index(int(np.argmin(rel)), rel.shape)
    where = [round(float(grids[a][idx[a]]), 6) for a in range(3)]
    if vol < 0 and rel.max() < 0:
        col.add("JACOBIAN_NEGATIVE", f"{ptr}/control_points", volume=vol)
    elif rel[idx] <= 0:
        col.add("JACOBIAN_FOLDED", f"{ptr}/control_points", value=float(rel[idx]), where=where)
    else:
        col.add("JACOBIAN_NOT_CERTIFIED", f"{ptr}/control_points", samples=int(rel.size), value=float(rel[idx]),
                nodes=nodes, budget=f"{budget:,} a solid" if nodes > budget else
                f"{max(left, 0):,} left of the document's {DOCUMENT_BUDGET_SOLIDS * budget:,}, after the solids "
                "certified before it")


LINK_GAP_LIMIT_MM = 1e-6   # common points must coincide this closely (#links); writers reach rounding


def _check_links(doc: dict, shapes: dict, solids: dict, col: Collector) -> None:
    links = doc.get("links") or []
    if not links:
        return
    seen: dict[frozenset, int] = {}
    samples = {s["id"]: s.get("samples") for s in doc.get("solids") or []
               if isinstance(s, dict) and isinstance(s.get("id"), str)}
    for i, k in enumerate(links):
        ptr = f"/links/{i}"
        ok = True
        for role in ("a", "b"):
            if k[role] not in shapes:
                col.add("LINK_TARGET_MISSING", f"{ptr}/{role}", role=role, id=k[role])
                ok = False
        if not ok:
            continue
        if k["a"] == k["b"]:
            col.add("LINK_SELF", f"{ptr}/b", id=k["b"])
            continue
        pa = _array_ok(k["a_parameters"], f"{ptr}/a_parameters", col)
        pb = _array_ok(k["b_parameters"], f"{ptr}/b_parameters", col)
        if pa is None or pb is None:
            continue
        if pa.ndim != 2 or pa.shape[1] != 3 or pa.shape != pb.shape or not len(pa):
            bad_side = "a" if (pa.ndim != 2 or pa.shape[-1] != 3 or not len(pa)) else "b"
            col.add("LINK_SHAPE", f"{ptr}/{bad_side}_parameters/shape", a=list(pa.shape), b=list(pb.shape))
            continue
        pair = frozenset((k["a"], k["b"]))
        if pair in seen:
            col.add("LINK_DUPLICATE", f"{ptr}/b", a=k["a"], b=k["b"], first=seen[pair])
            continue
        seen[pair] = i
        flat = np.vstack([pa, pb])
        bad = np.flatnonzero(np.any(~((flat >= 0.0) & (flat <= 1.0)), axis=1))
        if bad.size:
            side, row = ("a", int(bad[0])) if bad[0] < len(pa) else ("b", int(bad[0]) - len(pa))
            col.add("LINK_OUT_OF_DOMAIN", f"{ptr}/{side}_parameters/data/{3 * row}", count=int(bad.size),
                    value=flat[bad[0]].tolist())
            continue
        smp = samples.get(k["b"]) or {}
        arr = smp.get("parameters") if isinstance(smp, dict) else None
        known = set()
        if isinstance(arr, dict) and isinstance(arr.get("data"), list) and len(arr["data"]) % 3 == 0:
            d = arr["data"]
            known = {(d[j], d[j + 1], d[j + 2]) for j in range(0, len(d), 3)}
        missing = [r for r, row in enumerate(pb.tolist()) if tuple(row) not in known]
        if missing:
            col.add("LINK_NOT_SAMPLES", f"{ptr}/b_parameters/data/{3 * missing[0]}", b=k["b"], count=len(missing))
            continue
        if k["a"] in solids and k["b"] in solids:
            try:
                gap = np.linalg.norm(solids[k["a"]].evaluate(pa) - solids[k["b"]].evaluate(pb), axis=1)
            except Exception as exc:  # never raise on a document
                col.add("INTERNAL_CHECK_ERROR", ptr, reason=f"{type(exc).__name__}: {exc}")
                continue
            worst = int(np.argmax(gap))
            if not gap[worst] <= LINK_GAP_LIMIT_MM:
                col.add("LINK_GAP", f"{ptr}/b_parameters/data/{3 * worst}", a=k["a"], b=k["b"],
                        gap=float(gap[worst]), index=worst, limit=LINK_GAP_LIMIT_MM)


def _check_nesting(doc: dict, shapes: dict, solids: dict, col: Collector) -> None:
    links = doc.get("nesting") or []
    parent_of: dict[str, tuple[str, int]] = {}
    for i, n in enumerate(links):
        ptr = f"/nesting/{i}"
        ok = True
        for role in ("child", "parent"):
            if n[role] not in shapes:
                col.add("NESTING_TARGET_MISSING", f"{ptr}/{role}", role=role, id=n[role])
                ok = False
        if not ok:
            continue
        if n["child"] == n["parent"]:
            col.add("NESTING_SELF", f"{ptr}/child", id=n["child"])
            continue
        if n["child"] in parent_of:
            col.add("NESTING_MULTIPLE_PARENTS", f"{ptr}/child", id=n["child"], first=parent_of[n["child"]][0],
                    second=n["parent"])
            continue
        parent_of[n["child"]] = (n["parent"], i)
        params = _array_ok(n["parameters"], f"{ptr}/parameters", col)
        if params is None:
            continue
        child_lattice, child_topology = shapes[n["child"]]
        if n["stores"] == "control_points":
            need = [*child_lattice, 3] if child_lattice else None
        else:   # one sample per control point of the child, at the maxima of its basis functions (#nesting)
            need = [math.prod(child_lattice), 3] if child_lattice else None
        if need is not None and list(params.shape) != need:
            col.add("NESTING_SHAPE", f"{ptr}/parameters/shape", got=list(params.shape), need=need)
            continue
        flat = params.reshape(-1, 3)
        bad = np.flatnonzero(np.any((flat < 0.0) | (flat > 1.0), axis=1))
        if bad.size:
            col.add("NESTING_OUT_OF_DOMAIN", f"{ptr}/parameters/data/{3 * int(bad[0])}", count=int(bad.size),
                    value=flat[bad[0]].tolist())
            continue
        if n["stores"] == "sample_points" and child_topology == "cylinder" and child_lattice \
                and n["parent"] in solids:
            # the rows of one w index at the child's axis locate one point of the parent (#nesting); the parent
            # was built (its checks reached its samples), the rows' count and domain were checked just above
            try:
                located = solids[n["parent"]].evaluate(flat).reshape(*child_lattice, 3)
                split = _axis_split(located)
            except Exception as exc:  # never raise on a document
                col.add("INTERNAL_CHECK_ERROR", ptr, reason=f"{type(exc).__name__}: {exc}")
                continue
            if split is not None:
                col.add("NESTING_AXIS_SPLIT", f"{ptr}/parameters", child=n["child"], parent=n["parent"],
                        n_v=child_lattice[1], k=split[0], spread=split[1], relative=split[2])
    # cycles: follow parents
    for start in parent_of:
        seen = [start]
        cur = start
        while cur in parent_of:
            cur = parent_of[cur][0]
            if cur in seen:
                cyc = seen[seen.index(cur):] + [cur]
                if cur == start == min(cyc[:-1]):  # once per cycle: at the link of its smallest child id
                    col.add("NESTING_CYCLE", f"/nesting/{parent_of[start][1]}", cycle=" -> ".join(cyc))
                break
            seen.append(cur)


def _check_semantics(doc: dict, col: Collector, certify: str) -> dict:
    solids: dict = {}
    spent = [0]                           # certificate nodes used on this document
    shapes: dict = {}
    first_index: dict[str, int] = {}
    for i, s in enumerate(doc.get("solids", [])):
        sid = s.get("id") if isinstance(s, dict) else None
        if not isinstance(sid, str):
            continue                      # the schema said so
        if sid in first_index:
            col.add("SOLID_ID_DUPLICATE", f"/solids/{i}/id", id=sid, first=first_index[sid])
            continue
        first_index[sid] = i
        if col.has(f"/solids/{i}"):
            shapes[sid] = (None, None)    # a nesting link may name it; its lattice and topology are not known
            continue
        cp_shape = s["control_points"]["shape"]
        lattice = cp_shape[:3] if len(cp_shape) == 4 else None
        shapes[sid] = (lattice, s["topology"])
        try:
            solid = _check_solid(i, s, col, certify, spent)
        except Exception as exc:  # never raise on a document
            col.add("INTERNAL_CHECK_ERROR", f"/solids/{i}", reason=f"{type(exc).__name__}: {exc}")
            solid = None
        if solid is not None:
            solids[sid] = solid
    if not col.has("/nesting") and not _schema_blocks(col, nesting=True):
        _check_nesting(doc, shapes, solids, col)
    if not col.has("/links") and not _schema_blocks(col, nesting=True):
        _check_links(doc, shapes, solids, col)
    if not any(i.severity == "error" for i in col.items.values()):
        for check in _DOCUMENT_CHECKS:
            try:
                check(doc, solids, col)
            except Exception as exc:  # never raise on a document
                col.add("INTERNAL_CHECK_ERROR", "", reason=f"{getattr(check, '__module__', '')}: "
                                                          f"{type(exc).__name__}: {exc}")
    return solids


_DOCUMENT_CHECKS: list = []


def register_document_check(check) -> None:
    """The validator's extension point for checks that need later stages (fibres, nesting: ``_anatomy``).

    ``check(doc, solids, collector)`` runs after the semantic layer found no
    error, with the parsed document, the solids it built (id to BSplineSolid)
    and the collector whose ``add(code, pointer, **args)`` records an issue.
    """
    if check not in _DOCUMENT_CHECKS:
        _DOCUMENT_CHECKS.append(check)


def _check_strict(doc: dict, col: Collector) -> None:
    for err in _validators()["strict"].iter_errors(doc):
        _map_schema_error(err, col, newer_minor=False, strict=True)
    lic = (doc.get("provenance") or {}).get("license")
    if isinstance(lic, str):
        ids = [t for t in lic.replace("(", " ").replace(")", " ").split() if t not in ("AND", "OR", "WITH")]
        for t in ids:
            if t not in SPDX_KNOWN:
                col.add("LICENSE_UNKNOWN", "/provenance/license", license=t)


# ------------------------------------------------------------------ entry points
def finish_report(col: Collector, path: str, version, strict: bool, max_issues: int) -> Report:
    """The :class:`Report` of a collector: issues sorted by severity, pointer and code, counts of every one,
    the list cut at ``max_issues`` (``REPORT_TRUNCATED``). Internal interface (``_usd``)."""
    issues = sorted(col.items.values(), key=lambda i: (SEVERITIES.index(i.severity), i.pointer, i.code))
    counts = dict.fromkeys(SEVERITIES, 0)
    for i in issues:
        counts[i.severity] += i.count
    report = Report(path=path, format_version=version, counts=counts, strict=strict)
    if len(issues) > max_issues:
        left = len(issues) - max_issues
        c = CODES["REPORT_TRUNCATED"]
        issues = issues[:max_issues] + [Issue("REPORT_TRUNCATED", c.severity, "", c.template.format(left_out=left),
                                              {"left_out": left}, 1, f"{SPEC}#{c.anchor}")]
        report.truncated = True
    report.issues = issues
    return report


def validate_document(doc, *, path: str = "<document>", strict: bool = False, certify: str = "auto",
                      max_issues: int = 100, return_document: bool = False):
    """Validate a parsed document (a dict, as ``json.load`` gives). Returns a :class:`Report`; with
    ``return_document``, ``(report, migrated document or None)`` (None when the report has an error), like
    :func:`validate_bytes` and :func:`validate_file`."""
    certify_mode(certify)
    report, migrated = _validate_parsed(doc, Collector(), path=path, strict=strict, certify=certify,
                                        max_issues=max_issues)
    return (report, migrated) if return_document else report


def _validate_parsed(doc, col: Collector, *, path: str, strict: bool, certify: str, max_issues: int):
    """The layers after reading, into ``col``: ``(report, migrated document or None)``."""
    version = doc.get("format_version") if isinstance(doc, dict) else None
    migrated = None
    try:
        if not isinstance(doc, dict):
            col.add("JSON_NOT_OBJECT", got=type(doc).__name__)
        elif _check_version(doc, col):
            mine = parse_version(FORMAT_VERSION)
            assert mine is not None  # FORMAT_VERSION is a valid "MAJOR.MINOR"
            newer = (parse_version(doc.get("format_version")) or (0, 0)) > mine
            migrated = migrate(doc)
            _check_schema(migrated, col, newer_minor=newer)
            if not _schema_blocks(col):
                migrated = _integers(migrated)
                with np.errstate(over="ignore", invalid="ignore"):   # hostile magnitudes: judged, not warned about
                    _check_semantics(migrated, col, certify)
            if strict:
                _check_strict(migrated, col)
    except Exception as exc:  # the validator never raises on a document
        col.add("INTERNAL_CHECK_ERROR", reason=f"{type(exc).__name__}: {exc}")
    report = finish_report(col, path, version if isinstance(version, str) else None, strict, max_issues)
    return report, (migrated if report.counts["error"] == 0 else None)


def _schema_blocks(col: Collector, *, nesting: bool = False) -> bool:
    """Schema errors outside the solids and nesting stop the semantic layer (it needs their structure); with
    ``nesting``, any schema error at the nesting links or the solids list itself stops the nesting checks."""
    for i in col.items.values():
        if i.severity != "error" or not i.code.startswith("SCHEMA_"):
            continue
        if nesting and (i.pointer.startswith("/nesting") or i.pointer == "/solids"):
            return True
        if not (i.pointer.startswith("/solids/") or i.pointer.startswith("/nesting/")):
            return True
    return False


def validate_bytes(data: bytes, *, path: str = "<bytes>", strict: bool = False, certify: str = "auto",
                   max_issues: int = 100, return_document: bool = False):
    """Validate raw bytes of a document. Returns a :class:`Report` (and the migrated document if asked)."""
    certify_mode(certify)
    col = Collector()
    doc = parse_bytes(data, col)
    if doc is None:
        report = finish_report(col, path, None, strict, max_issues)
        return (report, None) if return_document else report
    report, migrated = _validate_parsed(doc, col, path=path, strict=strict, certify=certify, max_issues=max_issues)
    return (report, migrated) if return_document else report


def validate_file(path, *, strict: bool = False, certify: str = "auto", max_issues: int = 100,
                  return_document: bool = False):
    """Validate a document file. Never raises on bad input: an unreadable file is a FILE_UNREADABLE issue.

    ``certify`` is ``"auto"`` (prove det J > 0 within the default budget of 6,000,000 certificate nodes
    per solid and twice that per document, sample beyond it), ``"auto:N"`` (a budget of N nodes per solid,
    2N per document), ``"all"`` or ``"none"``.
    """
    certify_mode(certify)
    p = Path(path)
    try:
        if p.exists() and not p.is_file():
            raise OSError(0, "not a regular file (a device, a pipe or a folder)")
        size = p.stat().st_size
        if size > LIMITS["document_bytes"]:
            col = Collector()
            col.add("DOCUMENT_TOO_LARGE", size=size, limit=LIMITS["document_bytes"])
            report = finish_report(col, str(path), None, strict, max_issues)
            return (report, None) if return_document else report
        with open(p, "rb") as fh:              # capped: a device or a growing file reports no honest size
            data = fh.read(LIMITS["document_bytes"] + 1)
        if len(data) > LIMITS["document_bytes"]:
            col = Collector()
            col.add("DOCUMENT_TOO_LARGE", size=f"more than {LIMITS['document_bytes']}", limit=LIMITS["document_bytes"])
            report = finish_report(col, str(path), None, strict, max_issues)
            return (report, None) if return_document else report
    except OSError as exc:
        col = Collector()
        col.add("FILE_UNREADABLE", reason=exc.strerror or str(exc))
        report = finish_report(col, str(path), None, strict, max_issues)
        return (report, None) if return_document else report
    return validate_bytes(data, path=str(path), strict=strict, certify=certify, max_issues=max_issues,
                          return_document=return_document)
