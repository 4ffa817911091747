"""Packaging: the sdist builds a complete wheel offline, and that wheel works installed outside the source tree.

The checkout is copied first (``git ls-files``: what a clone holds, plus untracked files that are not
ignored), so that a stale ``myosolid.egg-info`` of the working tree cannot add files to the sdist and the
build writes nothing into the working tree. ``python -m build --no-isolation`` builds the sdist and then
the wheel from the unpacked sdist, without network. The wheel goes into a fresh venv outside the source
tree; the dependencies come from this environment's site-packages through a ``.pth`` file (a plain path
line: ``.pth`` files in that folder, the editable install's among them, are not run).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import textwrap
import zipfile
from pathlib import Path

import pytest

import myosolid as ms

ROOT = Path(__file__).resolve().parents[1]
DOCUMENT = ROOT / "muscles" / "vhf-right-soleus" / "vhf-right-soleus.myosolid.json"

# The data the package reads at run time, relative to myosolid/schemas (a link to schema/ in a checkout).
SCHEMA_FILES = (
    "1.0/catalogue.schema.json",
    "1.0/document.schema.json",
    "1.0/report.schema.json",
    "1.0/strict.schema.json",
    "1.1/catalogue.schema.json",
    "1.1/document.schema.json",
    "1.1/report.schema.json",
    "1.1/strict.schema.json",
    "usd/1.0/plugInfo.json",
    "usd/1.0/generatedSchema.usda",
    "usd/1.0/schema.usda",
    "usd/1.0/README.md",
    "usd/1.1/plugInfo.json",
    "usd/1.1/generatedSchema.usda",
    "usd/1.1/schema.usda",
    "usd/1.1/README.md",
)
DIST_INFO_FILES = ("METADATA", "WHEEL", "RECORD", "entry_points.txt", "licenses/LICENSE")
SDIST_FILES = (
    "PKG-INFO",
    "pyproject.toml",
    "README.md",
    "LICENSE",
    "MANIFEST.in",
    "reference_impl/myosolid/py.typed",
    *(f"reference_impl/myosolid/schemas/{f}" for f in SCHEMA_FILES),
    *(f"schema/{f}" for f in SCHEMA_FILES),
)
LICENSE_METADATA = ("License-Expression: MIT", "License-File: LICENSE")


def _run(cmd, *, timeout=120, **kw):
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout, **kw)


def _explain(r) -> str:
    command = " ".join(map(str, r.args))
    return f"{command} exited {r.returncode}\n--- stdout\n{r.stdout[-4000:]}\n--- stderr\n{r.stderr[-4000:]}"


def _copy_checkout(dest: Path) -> None:
    """Copy the files of the checkout (tracked, and untracked but not ignored) to ``dest``; links stay links."""
    if shutil.which("git") is None:
        pytest.fail("tests/test_packaging.py copies the checkout with `git ls-files`, and git was not found")
    r = _run(["git", "-C", ROOT, "ls-files", "-z", "--cached", "--others", "--exclude-standard"])
    assert r.returncode == 0, _explain(r)
    for rel in sorted(set(filter(None, r.stdout.split("\0")))):
        src, dst = ROOT / rel, dest / rel
        if not os.path.lexists(src):  # deleted in the working tree, not yet in the index
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            os.symlink(os.readlink(src), dst)
        else:
            shutil.copy2(src, dst)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(sdist, wheel, build output): the sdist from a copy of the checkout, then the wheel from that sdist."""
    for module, need in (("build", "build"), ("setuptools", "setuptools>=77")):
        if importlib.util.find_spec(module) is None:
            pytest.fail(f"the packaging test needs {need} in this environment (offline builds use no isolation): "
                        f"{sys.executable} -m pip install -e '.[dev]'")
    base = tmp_path_factory.mktemp("packaging")
    src, dist = base / "src", base / "dist"
    _copy_checkout(src)
    # No --sdist and no --wheel: build makes the sdist, then the wheel from the unpacked sdist.
    r = _run([sys.executable, "-m", "build", "--no-isolation", "--outdir", dist, src], timeout=300)
    assert r.returncode == 0, "building the sdist and wheel failed (setuptools>=77 and build need to be " \
                              "installed: pip install -e '.[dev]')\n" + _explain(r)
    name = f"myosolid-{ms.__version__}"
    sdist, wheel = dist / f"{name}.tar.gz", dist / f"{name}-py3-none-any.whl"
    assert sorted(p.name for p in dist.iterdir()) == sorted([sdist.name, wheel.name])
    return sdist, wheel, r.stdout + r.stderr


def _modules() -> list[str]:
    return sorted(p.name for p in (ROOT / "reference_impl" / "myosolid").glob("*.py"))


class TestBuild:
    def test_no_setuptools_warnings(self, built):
        *_, output = built
        warnings = [line for line in output.splitlines() if line.startswith("WARNING") or line.strip() == "!!"]
        assert warnings == [], output[-6000:]

    def test_sdist_members(self, built):
        sdist, _, _ = built
        top = sdist.name.removesuffix(".tar.gz")
        with tarfile.open(sdist) as tar:
            members = {m.name.removeprefix(top + "/"): m for m in tar.getmembers()}
            pkg_info = tar.extractfile(f"{top}/PKG-INFO").read().decode()
            license_text = tar.extractfile(f"{top}/LICENSE").read().decode()
        need = set(SDIST_FILES) | {f"reference_impl/myosolid/{m}" for m in _modules()}
        assert need - set(members) == set()
        odd = [n for n, m in members.items() if not (m.isfile() or m.isdir())]
        assert odd == [], "the sdist must hold real files, not links (the schemas link included)"
        assert members["reference_impl/myosolid/schemas"].isdir()
        assert [line for line in LICENSE_METADATA if line not in pkg_info.splitlines()] == []
        assert license_text == (ROOT / "LICENSE").read_text()
        assert "Copyright (c) 2026 Myosolid developers" in license_text

    def test_wheel_members(self, built):
        _, wheel, _ = built
        dist_info = f"myosolid-{ms.__version__}.dist-info/"
        with zipfile.ZipFile(wheel) as z:
            names = set(z.namelist())
            metadata = z.read(dist_info + "METADATA").decode()
            entry_points = z.read(dist_info + "entry_points.txt").decode()
            license_text = z.read(dist_info + "licenses/LICENSE").decode()
        package = {n for n in names if not n.startswith(dist_info)}
        # Exactly the modules and the data: no tests, no link, nothing from MANIFEST.in.
        assert package == ({f"myosolid/{m}" for m in _modules()} | {"myosolid/py.typed"}
                           | {f"myosolid/schemas/{f}" for f in SCHEMA_FILES})
        assert {dist_info + f for f in DIST_INFO_FILES} - names == set()
        assert [line for line in LICENSE_METADATA if line not in metadata.splitlines()] == []
        assert "myosolid = myosolid.cli:main" in entry_points
        assert license_text == (ROOT / "LICENSE").read_text()


@pytest.fixture(scope="module")
def installed(built, tmp_path_factory):
    """(python, bin folder, environment, work folder) of a fresh venv holding the wheel."""
    _, wheel, _ = built
    base = tmp_path_factory.mktemp("fresh")
    venv, work = base / "venv", base / "work"
    work.mkdir()
    r = _run([sys.executable, "-m", "venv", "--without-pip", venv])
    assert r.returncode == 0, _explain(r)
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    python = bindir / ("python.exe" if os.name == "nt" else "python")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "PXR_PLUGINPATH_NAME")}
    env.update(PATH=str(bindir) + os.pathsep + env.get("PATH", ""), PYTHONNOUSERSITE="1")
    # pip runs on the fresh interpreter (--python) before the .pth exists, so it sees only the fresh venv.
    r = _run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index",
              "--disable-pip-version-check", "--no-input", wheel], env=env, cwd=work)
    assert r.returncode == 0, _explain(r)
    r = _run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], env=env, cwd=work)
    assert r.returncode == 0, _explain(r)
    site = Path(r.stdout.strip())
    ours = dict.fromkeys(sysconfig.get_path(k) for k in ("purelib", "platlib"))
    (site / "myosolid_test_dependencies.pth").write_text("".join(f"{p}\n" for p in ours))
    return python, bindir, env, work


def _in_venv(path, installed) -> bool:
    python, *_ = installed
    return Path(path).resolve().is_relative_to(python.parent.parent.resolve())


class TestInstalledWheel:
    def test_imports_from_the_fresh_venv(self, installed):
        python, _, env, work = installed
        code = "import json, myosolid; print(json.dumps([myosolid.__file__, str(myosolid.usd_plugin_path())]))"
        r = _run([python, "-c", code], env=env, cwd=work)
        assert r.returncode == 0, _explain(r)
        module, plugin = json.loads(r.stdout)
        assert _in_venv(module, installed), f"myosolid resolved to {module}, not to the fresh venv"
        assert _in_venv(plugin, installed), f"the USD plugin folder is {plugin}, not in the fresh venv"
        assert not Path(module).resolve().is_relative_to(ROOT.resolve())

    def test_validate_strict(self, installed):
        _, bindir, env, work = installed
        doc = work / "soleus.myosolid.json"
        shutil.copyfile(DOCUMENT, doc)
        r = _run([bindir / "myosolid", "validate", doc.name, "--strict"], env=env, cwd=work)
        assert r.returncode == 0, _explain(r)
        assert "0 failed" in r.stdout

    def test_usd_export_and_register(self, installed):
        python, bindir, env, work = installed
        doc = work / "usd.myosolid.json"
        shutil.copyfile(DOCUMENT, doc)
        r = _run([bindir / "myosolid", "export", doc.name, "--to", "usd", "-o", "soleus.usda"], env=env, cwd=work)
        assert r.returncode == 0, _explain(r)
        assert (work / "soleus.usda").stat().st_size > 0
        code = textwrap.dedent("""
            import json, myosolid
            myosolid.usd_register()
            from pxr import Plug, Usd
            stage = Usd.Stage.Open("soleus.usda")
            solids = [p for p in stage.Traverse() if p.GetTypeName() == "MyosolidBSplineSolid"]
            print(json.dumps({"plugin": Plug.Registry().GetPluginWithName("myosolidSchema").path,
                              "solids": len(solids), "typed": all(p.IsA(Usd.Typed) for p in solids)}))
        """)
        r = _run([python, "-c", code], env=env, cwd=work)
        assert r.returncode == 0, _explain(r)
        out = json.loads(r.stdout.strip().splitlines()[-1])
        assert _in_venv(out["plugin"], installed), out
        assert out["solids"] >= 1 and out["typed"], out

    def test_mesh_export(self, installed):
        _, bindir, env, work = installed
        doc = work / "mesh.myosolid.json"
        shutil.copyfile(DOCUMENT, doc)
        r = _run([bindir / "myosolid", "export", doc.name, "--to", "vtu", "-o", "soleus.vtu"], env=env, cwd=work)
        assert r.returncode == 0, _explain(r)
        assert (work / "soleus.vtu").stat().st_size > 0

    def test_missing_plugin_files_are_named(self, installed):
        python, _, env, work = installed
        code = "import myosolid; print(myosolid.usd_plugin_path())"
        r = _run([python, "-c", code], env=env, cwd=work)
        assert r.returncode == 0, _explain(r)
        info = Path(r.stdout.strip()) / "plugInfo.json"
        hidden = info.with_name("plugInfo.json.hidden")
        info.rename(hidden)
        try:
            code = textwrap.dedent("""
                import myosolid
                try:
                    myosolid.usd_register()
                except myosolid.MyosolidError as exc:
                    print(exc.code, exc)
            """)
            r = _run([python, "-c", code], env=env, cwd=work)
        finally:
            hidden.rename(info)
        assert r.returncode == 0, _explain(r)
        assert r.stdout.startswith("USD_PLUGIN_MISSING ") and "plugInfo.json" in r.stdout, r.stdout
