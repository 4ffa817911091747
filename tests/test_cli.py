"""The command line: help on every command, the demo, exit codes."""

import subprocess
import sys

import pytest

from myosolid.cli import build_parser, main


def _commands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(sub.choices)


class TestCli:
    @pytest.mark.parametrize("command", _commands())
    def test_help(self, command, capsys):
        with pytest.raises(SystemExit) as info:
            main([command, "--help"])
        assert info.value.code == 0
        assert "usage: myosolid " + command in capsys.readouterr().out

    def test_demo_writes_meshes(self, tmp_path, capsys):
        assert main(["demo", "-o", str(tmp_path)]) == 0
        out = capsys.readouterr().out
        assert "exact volume" in out and "watertight True" in out
        import trimesh
        mesh = trimesh.load(tmp_path / "deformed.stl")
        assert mesh.is_watertight

    def test_module_entry_and_no_command(self):
        r = subprocess.run([sys.executable, "-m", "myosolid"], capture_output=True, text=True)
        assert r.returncode == 2 and "usage" in r.stdout
