"""The consumers the export tests run: CalculiX, the Khronos glTF-Validator, gmsh, OpenSim, MuJoCo.

A missing tool skips its tests in a plain ``make test`` (with the reason and how to install it), and fails
them when ``MYOSOLID_REQUIRE_SOLVERS=1`` (set by ``.ci/run``), so CI never skips them.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from myosolid._versions import FORMAT_VERSION

ROOT = Path(__file__).resolve().parents[1]
GLTF_DIR = ROOT / "validators" / "gltf"
REQUIRED = os.environ.get("MYOSOLID_REQUIRE_SOLVERS") == "1"


def missing(what: str, how: str):
    msg = f"{what} is not installed ({how})"
    if REQUIRED:
        pytest.fail(f"{msg}; MYOSOLID_REQUIRE_SOLVERS=1 forbids skipping")
    pytest.skip(msg)


def ccx() -> str:
    exe = shutil.which("ccx") or shutil.which("ccx_2.20") or shutil.which("ccx_2.21")
    if not exe:
        missing("CalculiX (ccx)", "apt-get install calculix-ccx; .ci/run does it")
    return exe


def module(name: str):
    """An importable consumer (gmsh, opensim, mujoco): the dev extras install them."""
    import importlib
    try:
        return importlib.import_module(name)
    except ImportError:
        missing(f"the {name} Python package", "pip install -e '.[dev]'; make test does it")


def gmsh():
    return module("gmsh")


def gltf_validate(path) -> dict:
    """The glTF-Validator's report of one file: errors, warnings, infos, hints, messages."""
    node = shutil.which("node")
    if not node or not (GLTF_DIR / "node_modules" / "gltf-validator").is_dir():
        missing("the Khronos glTF-Validator", "npm ci --prefix validators/gltf; .ci/run does it")
    out = subprocess.run([node, str(GLTF_DIR / "validate.js"), str(path)], capture_output=True, text=True,
                         timeout=120)
    if out.returncode not in (0, 1):
        raise AssertionError(f"glTF-Validator failed: {out.stderr}")
    return json.loads(out.stdout.splitlines()[0])


AJV_DIR = ROOT / "validators" / "ajv"


def ajv_verdicts(files, *, strict_profile: bool = False) -> dict:
    """ajv's verdicts (strict mode, JSON Schema 2020-12) on documents: {path: {parsed, valid, errors}}."""
    node = shutil.which("node")
    if not node or not (AJV_DIR / "node_modules" / "ajv").is_dir():
        missing("ajv", "npm ci --prefix validators/ajv; .ci/run does it")
    cmd = [node, str(AJV_DIR / "validate.js"), "--schemas", str(ROOT / "schema" / FORMAT_VERSION)]
    out = subprocess.run(cmd + (["--strict-profile"] if strict_profile else []) + [str(f) for f in files],
                         capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise AssertionError(f"ajv could not run (exit {out.returncode}): {out.stderr or out.stdout}")
    return json.loads(out.stdout)
