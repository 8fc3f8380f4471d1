"""The ``mavdob`` console command: one subcommand per module ``mavdob/cmd_<name>.py``.

Each command module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
Modules are imported only when their command runs, so ``mavdob table2`` never loads MAVLink.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

COMMANDS = {
    "table2": "mavdob.cmd_table2",
    "controller": "mavdob.cmd_controller",
    "fly": "mavdob.cmd_fly",
    "replay": "mavdob.cmd_replay",
    "proxy": "mavdob.cmd_proxy",
    "fuzz": "mavdob.cmd_fuzz",
    "robustness": "mavdob.cmd_robustness",
}


def _available() -> dict[str, str]:
    out = {}
    for name, module in COMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            out[name] = module
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    available = _available()
    parser = argparse.ArgumentParser(
        prog="mavdob",
        description="Quadrotor controller with the periodic-disturbance observers of Zaki & Unel.",
        epilog="Run 'mavdob COMMAND --help' for a command's options and an example.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    # Build only the parser of the command asked for, so that its imports stay local.
    wanted = argv[0] if argv and argv[0] in available else None
    for name, module_name in available.items():
        if name == wanted:
            module = importlib.import_module(module_name)
            p = sub.add_parser(
                name, help=_escaped(module.HELP), description=module.HELP,
                epilog=getattr(module, "EXAMPLE", None), formatter_class=argparse.RawDescriptionHelpFormatter,
            )
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
        else:
            sub.add_parser(name, help=_escaped(_first_line(module_name)))
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except BrokenPipeError:
        # Output piped into e.g. 'head', which closed early: not an error of ours.
        sys.stderr.close()
        return 0


def _escaped(text: str) -> str:
    """argparse %-formats help strings (not descriptions): a literal % must be doubled."""
    return text.replace("%", "%%")


def _first_line(module_name: str) -> str:
    module = importlib.import_module(module_name)
    return module.HELP


if __name__ == "__main__":
    raise SystemExit(main())
