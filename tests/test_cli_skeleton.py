import subprocess
import sys

from vprfuse import __version__
from vprfuse.app.cli import main


def test_version_flag(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out


def test_help_runs_as_console_script():
    out = subprocess.run(
        [sys.executable, "-m", "vprfuse.app.cli", "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "vprfuse" in out
