"""Validation reports as text, JSON, JUnit XML and SARIF 2.1.0, for people and CI systems."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

from ._codes import CODES
from ._validate import SPEC_URL, Report
from ._version import __version__

__all__ = ["render", "FORMATS"]

FORMATS = ("text", "json", "junit", "sarif")
ROOT_POINTER = "(document)"   # how text and SARIF name the JSON Pointer "" (in JSON Pointer, "/" is another member)


def _text(reports: list[Report], strict: bool) -> str:
    lines = []
    for r in reports:
        c = r.counts
        state = "ok" if r.valid else "FAILED"
        lines.append(f"{r.path}: {state} ({c['error']} errors, {c['warning']} warnings, {c['info']} info, "
                     f"{c['hint']} hints)")
        for i in r.issues:
            times = f" (x{i.count})" if i.count > 1 else ""
            lines.append(f"  {i.severity}: {i.code} at {i.pointer or ROOT_POINTER}: {i.message}{times}")
    bad = sum(not r.valid for r in reports)
    lines.append(f"{len(reports)} files checked{' (strict)' if strict else ''}, {bad} failed")
    return "\n".join(lines) + "\n"


def _json(reports: list[Report], strict: bool) -> str:
    return json.dumps({"report_version": "1.0", "validator": f"myosolid {__version__}", "strict": strict,
                       "reports": [r.to_json() for r in reports]}, indent=2) + "\n"


def _junit(reports: list[Report], strict: bool) -> str:
    """One JUnit ``testcase`` per file, built with ElementTree (which escapes what XML needs)."""
    suite = ET.Element("testsuite", name="myosolid validate", tests=str(len(reports)),
                       failures=str(sum(not r.valid for r in reports)), errors="0")
    for r in reports:
        case = ET.SubElement(suite, "testcase", classname="myosolid.validate", name=r.path)
        if not r.valid:
            first = next((i for i in r.issues if i.severity == "error"), r.issues[0] if r.issues else None)
            fail = ET.SubElement(case, "failure", message=f"{first.code}: {first.message}" if first else "invalid",
                                 type="myosolid")
            fail.text = "\n".join(f"{i.severity} {i.code} at {i.pointer or ROOT_POINTER}: {i.message}"
                                  for i in r.issues)
        elif r.issues:
            ET.SubElement(case, "system-out").text = "\n".join(f"{i.severity} {i.code}: {i.message}" for i in r.issues)
    ET.indent(suite)
    return ET.tostring(suite, encoding="unicode", xml_declaration=True) + "\n"


_SARIF_LEVEL = {"error": "error", "warning": "warning", "info": "note", "hint": "note"}


def _sarif(reports: list[Report], strict: bool) -> str:
    used = sorted({i.code for r in reports for i in r.issues})
    rules = [{"id": c, "shortDescription": {"text": CODES[c].template},
              "helpUri": f"{SPEC_URL}#{CODES[c].anchor}",
              "defaultConfiguration": {"level": _SARIF_LEVEL[CODES[c].severity]}} for c in used]
    results = []
    for r in reports:
        for i in r.issues:
            level = _SARIF_LEVEL[i.severity]
            if strict and i.severity == "warning":
                level = "error"
            # code scanning needs a region: the issue's line where it is known, else the file's first line
            loc = {"physicalLocation": {"artifactLocation": {"uri": r.path}, "region": {"startLine": i.line or 1}},
                   "logicalLocations": [{"fullyQualifiedName": i.pointer or ROOT_POINTER, "kind": "member"}]}
            results.append({"ruleId": i.code, "level": level, "message": {"text": i.message},
                            "locations": [loc], "properties": {"pointer": i.pointer, "count": i.count,
                                                               "args": i.args}})
    log = {"$schema": "https://json.schemastore.org/sarif-2.1.0.json", "version": "2.1.0",
           "runs": [{"tool": {"driver": {"name": "myosolid", "version": __version__, "rules": rules}},
                     "results": results}]}
    return json.dumps(log, indent=2) + "\n"


def render(reports: list[Report], fmt: str, *, strict: bool = False) -> str:
    """Render reports in one of :data:`FORMATS`."""
    return {"text": _text, "json": _json, "junit": _junit, "sarif": _sarif}[fmt](reports, strict)
