"""The console commands as a user starts them: the installed entry points, in a fresh interpreter."""

import shutil
import subprocess
import sys

import pytest


def test_entry_point_imports_what_it_uses():
    # The console script does 'from mavdob.cli import main'; nothing else has imported
    # importlib.util in that interpreter (python -m or pytest would have).
    code = "import sys; from mavdob.cli import main; sys.exit(main(['--help']))"
    out = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for command in ("table2", "fly", "controller", "replay", "proxy", "robustness", "fuzz"):
        assert command in out.stdout


@pytest.mark.parametrize("script", ["mavdob", "mavdob-sim"])
def test_installed_console_scripts_start(script):
    path = shutil.which(script)
    if path is None:
        pytest.skip(f"{script} is not installed on PATH")
    out = subprocess.run([path, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage:" in out.stdout
