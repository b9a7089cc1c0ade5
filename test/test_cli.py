import subprocess
import sys
from pathlib import Path

import pytest

from dadt_ros.cli import build_parser, main


def test_every_subcommand_has_help(capsys):
    parser = build_parser()
    names = list(parser._subparsers._group_actions[0].choices)
    for name in names:
        try:
            main([name, "--help"])
        except SystemExit as exc:
            assert exc.code == 0
        assert "usage: dadt" in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_console_script_runs():
    out = subprocess.run(
        [sys.executable, "-m", "dadt_ros.cli", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and "dadt_ros" in out.stdout


def test_set_up_puts_the_cli_in_the_venv_bin():
    if sys.prefix == sys.base_prefix:
        pytest.skip("not running inside the project's virtual environment")
    dadt = Path(sys.prefix) / "bin" / "dadt"
    assert dadt.exists(), f"{dadt} missing: run scripts/setup_env.sh"
    out = subprocess.run([str(dadt), "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and "dadt_ros" in out.stdout
