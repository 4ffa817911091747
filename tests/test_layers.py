"""The README's layer rule, checked from the imports: modules import only earlier ones, and never another
module's underscore names.

The order is read from the README (its module table, after the shared base modules it names), so the
rule and its statement cannot drift apart.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "reference_impl" / "myosolid"
BASE = ["_errors", "_tolerances", "_typing", "_version", "_atomic", "_names", "_versions", "_outputs"]
# the conveniences the README names: a solid's boundary mesh and inversion call later stages at call time
LAZY = {("_solid", "_tessellate"), ("_solid", "_nesting")}


def readme_order() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text[text.index("| module | stage |"):]
    order = []
    for line in table.splitlines()[2:]:
        if not line.startswith("|"):
            break
        order += [m[:-3] for m in re.findall(r"`(\w+\.py)`", line.split("|")[1])]
    for base in BASE:
        assert f"`{base}.py`" in text, f"the README does not name the base module {base}"
    return BASE + order


def imports(path: Path):
    """(module imported, names, top level?) for every relative import of one module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                yield node.module, [a.name for a in node.names], id(node) in top, node.lineno
            else:
                for a in node.names:
                    yield a.name, [], id(node) in top, node.lineno


ORDER = readme_order()
MODULES = sorted(p.stem for p in PKG.glob("*.py") if p.stem not in ("__init__", "__main__"))


def test_the_table_names_every_module_once():
    assert sorted(ORDER) == MODULES
    assert len(ORDER) == len(set(ORDER))


def violations(module: str, path: Path) -> list[str]:
    """Every break of the layer rule in one module file."""
    out = []
    rank = ORDER.index(module)
    for target, names, top, line in imports(path):
        if target not in ORDER:
            out.append(f"{module}:{line} imports an unknown module {target}")
        elif ORDER.index(target) > rank and (top or (module, target) not in LAZY):
            out.append(f"{module}:{line} imports the later module {target}")
        private = [n for n in names if n.startswith("_") and n != "__version__"]
        if private:
            out.append(f"{module}:{line} imports {private} from {target}")
    # module objects bound by `from . import _x`, used as `_x._name`; and private attributes of objects from
    # elsewhere (`basis._t`): a private attribute a module reads must be one it defines itself
    tree = ast.parse(path.read_text(encoding="utf-8"))
    aliases = {t for t, names, _, _ in imports(path) if not names}
    own = {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))}
    own |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store)}
    own |= {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not node.attr.startswith("_") or node.attr.startswith("__"):
            continue
        if isinstance(node.value, ast.Name) and node.value.id in aliases:
            out.append(f"{module}:{node.lineno} uses {node.value.id}.{node.attr}")
        elif node.attr not in own:
            out.append(f"{module}:{node.lineno} reads {ast.unparse(node)}, private to another module")
    return out


@pytest.mark.parametrize("module", MODULES)
def test_layer_rule(module):
    assert violations(module, PKG / f"{module}.py") == []


def test_the_rule_can_fail(tmp_path):
    """A module written to break it every way is caught every way."""
    bad = tmp_path / "_basis.py"
    bad.write_text("from ._catalogue import build_catalogue\nfrom ._solid import _secret\nfrom . import _kernels\n"
                   "def f(b):\n    from ._export import export\n    return _kernels._private, b._t\n")
    found = violations("_basis", bad)
    assert found == ["_basis:1 imports the later module _catalogue", "_basis:2 imports the later module _solid",
                     "_basis:2 imports ['_secret'] from _solid", "_basis:5 imports the later module _export",
                     "_basis:6 uses _kernels._private", "_basis:6 reads b._t, private to another module"]
