"""The console commands as a user starts them: the installed entry points, in a fresh interpreter."""

import shutil
import subprocess
import sys

import pytest

from mavdob.commands import cli


def test_entry_point_imports_what_it_uses():
    # The console script does 'from mavdob.commands.cli import main'; nothing else has imported
    # importlib.util in that interpreter (python -m or pytest would have).
    code = "import sys; from mavdob.commands.cli import main; sys.exit(main(['--help']))"
    out = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for command in cli.COMMANDS:
        assert command in out.stdout


@pytest.mark.parametrize("script", ["mavdob", "mavdob-sim"])
def test_installed_console_scripts_start(script):
    path = shutil.which(script)
    if path is None:
        pytest.skip(f"{script} is not installed on PATH")
    out = subprocess.run([path, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage:" in out.stdout


def test_the_command_table_repeats_each_commands_own_help():
    """``mavdob --help`` reads the one-line helps from cli.COMMANDS without importing the command
    modules; they must say what the modules say."""
    import importlib

    from mavdob.commands import fuzz
    from mavdob.studies import fuzz as fuzz_study

    for name, (module_name, help_line) in cli.COMMANDS.items():
        assert importlib.import_module(module_name).HELP == help_line, name
    assert (fuzz.KINDS, fuzz.TARGETS) == (fuzz_study.KINDS, fuzz_study.TARGETS)


HEAVY = ("numpy", "scipy", "numba", "pymavlink", "matplotlib", "control", "dask", "distributed", "pyarrow", "pyulog")


@pytest.mark.parametrize("argv", [["--help"], *([c, "--help"] for c in cli.COMMANDS), "sim"])
def test_help_loads_no_numerics_and_no_mavlink(argv):
    """What makes ``--help`` fast (well under 0.5 s; timed in tools/bench_startup.py, not here):
    it imports none of the heavy packages."""
    if argv == "sim":
        call = "from sim_bridge.cli import main; main(['--help'])"
    else:
        call = f"from mavdob.commands.cli import main; main({argv!r})"
    code = (f"import sys\ntry:\n    {call}\nexcept SystemExit:\n    pass\n"
            f"print('LOADED', sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage:" in out.stdout
    assert out.stdout.strip().splitlines()[-1] == "LOADED []"
