"""Regenerates the parts of the spec that come from code: the field reference (from the schema's
descriptions), the code table (from the validator's registry), the examples and their inclusion
in the prose. ``python spec/generate.py --check`` changes nothing and exits 1 if anything is stale
(the test suite runs it).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

import myosolid as ms
from myosolid._document import dumps, to_document

HERE = Path(__file__).parent
V = HERE / ms.FORMAT_VERSION
SCHEMA = HERE.parent / "schema" / V.name / "document.schema.json"


def _type_of(node: dict, defs: dict) -> str:
    if "$ref" in node:
        return f"[{node['$ref'].split('/')[-1]}](#{node['$ref'].split('/')[-1].lower()})"
    if "allOf" in node and node["allOf"] and "$ref" in node["allOf"][0]:
        base = _type_of(node["allOf"][0], defs)
        if "items" in node:
            return f"{base} of {_type_of(node['items'], defs)}"
        return base
    if "const" in node:
        return f"`{json.dumps(node['const'])}`"
    if "enum" in node:
        return "one of " + ", ".join(f"`{json.dumps(e)}`" for e in node["enum"])
    t = node.get("type", "any")
    if t == "array" and "items" in node:
        return f"array of {_type_of(node['items'], defs)}"
    return str(t)


def _rows(node: dict, defs: dict) -> list[str]:
    props = node.get("properties", {})
    req = set(node.get("required", []))
    rows = []
    for name, sub in props.items():
        target = sub
        if "$ref" in sub:
            target = defs[sub["$ref"].split("/")[-1]]
        desc = sub.get("description") or target.get("description", "")
        rows.append(f"| `{name}` | {'yes' if name in req else 'no'} | {_type_of(sub, defs)} | {desc} |")
    return rows


def fields_md() -> str:
    schema = json.loads(SCHEMA.read_text())
    defs = schema["$defs"]
    out = [f"# Field reference, format {V.name}", "",
           f"Generated from `schema/{V.name}/document.schema.json` by `spec/generate.py`; do not edit by hand.", "",
           '## document <a id="document"></a>', "", schema["description"], "",
           "| member | required | type | description |", "| --- | --- | --- | --- |", *_rows(schema, defs)]
    for name, node in defs.items():
        if "properties" not in node:
            continue
        out += ["", f'## {name} <a id="{name.lower()}"></a>', "", node.get("description", ""), "",
                "| member | required | type | description |", "| --- | --- | --- | --- |", *_rows(node, defs)]
    simple = [(n, d) for n, d in defs.items() if "properties" not in d]
    out += ["", '## value types <a id="value-types"></a>', "", "| name | type | description |", "| --- | --- | --- |"]
    out += [f'| <a id="{n.lower()}"></a>`{n}` | {_type_of(d, defs)} | {d.get("description", "")} |' for n, d in simple]
    return "\n".join(out) + "\n"


def codes_md() -> str:
    from myosolid._codes import RAISED_PHASES

    def row(c, *cells):
        dep = " (deprecated)" if c.deprecated else ""
        cells = [x.replace("|", "\\|") for x in cells]
        return f"| `{c.code}`{dep} | " + " | ".join(cells) + f" | [{c.anchor}](format.md#{c.anchor}) |"

    validation = [c for c in ms.CODES.values() if c.phase not in RAISED_PHASES]
    raised = [c for c in ms.CODES.values() if c.phase in RAISED_PHASES]
    out = [f"# Codes, format {V.name}", "",
           "Generated from the registry (`reference_impl/myosolid/_codes.py`) by `spec/generate.py`; "
           "do not edit by hand. Codes are stable: never renamed, never reused.", "",
           "## Validation codes", "",
           "The codes of the issues in a validation report (`myosolid validate`).", "",
           "| code | phase | default severity | message | rule |", "| --- | --- | --- | --- | --- |"]
    out += [row(c, c.phase, c.severity, c.template) for c in validation]
    out += ["", "## Errors raised by the library and the command line", "",
            "The `code` of a `MyosolidError` raised by the Python API (raised by `library`; the command line "
            "prints it as `myosolid: error [CODE]: ...` and exits 1 unless the meaning says otherwise), and the "
            "codes of the command line's usage errors (raised by `cli`). Each error's message says what was got "
            "and what was needed; the meaning here says what the code stands for. Some validation codes are "
            "raised by the library too (`KNOT_COUNT`, `LATTICE_SHAPE`, `TOPOLOGY_PERIODIC`, ...), with the same "
            "meaning as above.", "",
            "| code | raised by | meaning | rule |", "| --- | --- | --- | --- |"]
    out += [row(c, c.phase, c.template) for c in raised]
    return "\n".join(out) + "\n"


def minimal_example() -> str:
    solid = ms.box((10.0, 10.0, 40.0), shape=(2, 2, 2), degree=1)
    m = ms.Muscle(
        solids={"block": ms.SolidRecord("block", solid, fibre_group="whole")},
        muscle={"name": "example", "side": "none", "species": "none (synthetic)"},
        frame={"description": "synthetic: origin at a corner of the block, z along the fibres",
               "axes": {"x": "unknown", "y": "unknown", "z": "inferior"}, "handedness": "right"},
        provenance={"method": "synthetic", "sources": [{"name": "myosolid.box", "kind": "synthetic"}],
                    "license": "CC0-1.0", "attribution": "Myosolid specification example (synthetic)"},
        generator="myosolid spec example")
    assert np.isclose(solid.volume(), 4000.0)
    return dumps(to_document(m))


def include(prose: str, files: dict[str, str]) -> str:
    def repl(m):
        name = m.group(1)
        lang = "json" if name.endswith(".json") else ""
        return f"<!-- include: {name} -->\n```{lang}\n{files[name]}```"
    return re.sub(r"<!-- include: (\S+) -->\n```[a-z]*\n.*?```", repl, prose, flags=re.S)


def spdx(prose: str) -> str:
    """The strict profile's licence identifiers, from the validator's list, between the spdx markers."""
    from myosolid._validate import SPDX_KNOWN
    ids = ", ".join(f"`{i}`" for i in sorted(SPDX_KNOWN))
    return re.sub(r"<!-- spdx -->\n.*?<!-- /spdx -->", lambda m: f"<!-- spdx -->\n{ids}.\n<!-- /spdx -->", prose,
                  flags=re.S)


def outputs() -> dict[Path, str]:
    examples = {"examples/minimal.myosolid.json": minimal_example()}
    out = {V / "fields.md": fields_md(), V / "codes.md": codes_md()}
    out.update({V / k: v for k, v in examples.items()})
    prose = (V / "format.md").read_text(encoding="utf-8")
    out[V / "format.md"] = spdx(include(prose, examples))
    return out


def main(argv: list[str]) -> int:
    check = "--check" in argv
    stale = []
    for path, text in outputs().items():
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            stale.append(str(path.relative_to(HERE.parent)))
            if not check:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text, encoding="utf-8")
    if check:
        if stale:
            print("stale (run python spec/generate.py):\n  " + "\n  ".join(stale))
            return 1
        print("spec is fresh")
        return 0
    print(f"spec regenerated: {len(stale)} files changed")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
