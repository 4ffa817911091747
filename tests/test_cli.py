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

    def test_demo_reconstructs_and_writes(self, tmp_path, capsys):
        assert main(["demo", "-o", str(tmp_path)]) == 0
        out = capsys.readouterr().out
        assert "contours: 31 planes" in out and "refitted in" in out and "det J positive" in out
        import trimesh

        import myosolid as ms
        mesh = trimesh.load(tmp_path / "vhf_soleus_stretched.stl")
        assert mesh.is_watertight
        assert ms.validate_file(tmp_path / "vhf_soleus.myosolid.json", strict=True).valid

    def test_module_entry_and_no_command(self):
        r = subprocess.run([sys.executable, "-m", "myosolid"], capture_output=True, text=True)
        assert r.returncode == 2 and "usage" in r.stdout
