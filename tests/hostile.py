"""A generator of hostile muscle documents: valid corpus documents, mutated with a fixed seed.

Nothing is stored: the corpus is made at test time (``tests/test_hostile.py`` runs a slice of it in
``make test``; ``benchmarks/fuzz_documents.py`` runs a larger campaign). Each mutant is ``(label, bytes)``;
the label says which base document and which mutations made it, so a failure can be replayed.

Mutations act on the parsed tree (delete a member, replace a value by another type, a huge or
non-finite number, a deep nest, a long array, a lone surrogate, a duplicated item) or on the text
(truncation, a flipped byte, a duplicated key, a byte-order mark).
"""

from __future__ import annotations

import copy
import json
import random
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASES = sorted((ROOT / "tests" / "conformance" / "valid").glob("*.myosolid.json"))

# placeholders replaced by raw JSON text after serialisation (json.dumps cannot write them)
_RAW = {
    "__HUGE_INT__": "9" * 5000,
    "__LONG_INT__": "1" * 400,
    "__LONG_DECIMAL__": "1" * 310 + ".5",
    "__TINY__": "1e-400",
    "__OVERFLOW__": "1e400",
    "__NAN__": "NaN",
    "__INF__": "-Infinity",
    "__SURROGATE__": '"\\ud800x"',
    "__DEEP__": "[" * 5000 + "]" * 5000,
    "__DEEP_OBJ__": '{"a":' * 3000 + "1" + "}" * 3000,
}
_VALUES = [None, True, False, 0, -1, 1.5, -0.0, 1e308, 2 ** 70, "", "x", "solid", [], {}, [{}], [[]], [0] * 7,
           {"": None}, "é" * 3, "../../etc/passwd", "/dev/zero"] + list(_RAW)


def _paths(node, prefix=()):
    """Every (path, value) of a JSON tree, iteratively."""
    out, stack = [], [(prefix, node)]
    while stack:
        p, v = stack.pop()
        out.append((p, v))
        if isinstance(v, dict):
            stack += [((*p, k), x) for k, x in v.items()]
        elif isinstance(v, list) and len(v) <= 64:
            stack += [((*p, i), x) for i, x in enumerate(v)]
    return out


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _mutate_tree(doc, rng: random.Random) -> str:
    entries = _paths(doc)
    path, value = entries[rng.randrange(len(entries))]
    if not path:
        return "root"
    parent = _get(doc, path[:-1])
    key = path[-1]
    op = rng.choice(["replace", "replace", "replace", "delete", "grow", "duplicate", "number"])
    if op == "delete":
        if isinstance(parent, dict):
            del parent[key]
        else:
            parent.pop(key)
    elif op == "grow" and isinstance(value, list):
        scalars = all(not isinstance(x, (list, dict)) for x in value)
        n = rng.choice([300, 5000, 100_001] if scalars else [300, 1_001, 5_000])
        parent[key] = (value * (n // max(len(value), 1) + 1))[:n] if value else [0] * n
    elif op == "duplicate" and isinstance(parent, list):
        parent.insert(key, value)
    elif op == "number" and isinstance(value, (int, float)) and not isinstance(value, bool):
        parent[key] = rng.choice([value * 1e300, -value, value + 1, 0, 10 ** rng.randrange(1, 30)])
    else:
        parent[key] = copy.deepcopy(rng.choice(_VALUES))   # never share a value between mutants
    return f"{op}:{'/'.join(map(str, path))}"


def _mutate_text(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    op = rng.choice(["truncate", "flip", "dupkey", "bom", "junk"])
    if op == "truncate":
        cut = rng.randrange(len(data))
        return data[:cut], f"truncate:{cut}"
    if op == "flip":
        i = rng.randrange(len(data))
        return data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1:], f"flip:{i}"
    if op == "dupkey":
        i = data.find(b'"id"')
        if i > 0:
            return data[:i] + b'"id": "again", ' + data[i:], "dupkey"
        return data + b" ", "dupkey:none"
    if op == "bom":
        return b"\xef\xbb\xbf" + data, "bom"
    return data + rng.choice([b"x", b"\x00", b"]", b"{}"]), "junk"


def mutants(n: int, seed: int = 0):
    """``n`` hostile documents ``(label, bytes)``, the same for the same seed."""
    rng = random.Random(seed)
    texts = [p.read_text() for p in BASES]
    for k in range(n):
        b = rng.randrange(len(BASES))
        doc = json.loads(texts[b])
        labels = []
        for _ in range(rng.choice([1, 1, 2, 3])):
            labels.append(_mutate_tree(doc, rng))
        text = json.dumps(doc)
        if len(text) > 20_000_000:      # two grows compounded: keep the corpus small, take the base instead
            text = texts[b]
            labels.append("too-big:base")
        for raw, rep in _RAW.items():
            text = text.replace(f'"{raw}"', rep)
        data = text.encode("utf-8", "surrogatepass")
        if rng.random() < 0.15:
            data, lab = _mutate_text(data, rng)
            labels.append(lab)
        yield f"{k}:{BASES[b].name}:{','.join(labels)}", data
