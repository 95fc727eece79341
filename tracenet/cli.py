"""`tracenet`: one CLI, one module per subcommand (tracenet/commands/<name>.py).

Each command module defines HELP, add_arguments(parser) and run(args) -> int. Modules import
only the standard library at the top; what they need (torch, onnxruntime, ...) is imported
inside run(), so `tracenet run` works on a robot that has no torch.

Errors from bad input (TraceNetError, OSError, ValueError) are printed as one line,
``error: ...``, with exit status 1; --debug shows the traceback instead.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__

# Subcommand name -> module under tracenet.commands (in the order --help lists them).
COMMANDS = {
    "sim": "sim",
    "check": "check",
    "show": "show",
    "label": "label",
    "train": "train",
    "evaluate": "evaluate",
    "export": "export",
    "run": "run",
    "controller-sim": "controller_sim",
    "firmware-c": "firmware_c",
    "bench": "bench",
    "install-service": "install_service",
    "import": "import_",
    "demo": "demo",
}


def _available_commands():
    for name, module in COMMANDS.items():
        try:
            yield name, importlib.import_module(f"tracenet.commands.{module}")
        except ModuleNotFoundError as e:
            if e.name != f"tracenet.commands.{module}":
                raise  # a real missing dependency inside a command module: a bug


class OneLineErrorParser(argparse.ArgumentParser):
    """A usage mistake is one line too, like every other error (argparse prints the whole
    usage block first); subparsers inherit the class."""

    def error(self, message):
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="tracenet",
        description="Road affordances from a robot's own drives: simulate, label, train, export, run.")
    parser.add_argument("--version", action="version", version=f"tracenet {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in _available_commands():
        p = sub.add_parser(name, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show tracebacks instead of one-line errors")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser




def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - the one place that turns errors into exit codes
        if getattr(args, "debug", False):
            raise
        from runtime.errors import TraceNetError

        known = isinstance(e, (TraceNetError, OSError, ValueError))
        msg = str(e) if known else f"{type(e).__name__}: {e} (a bug: rerun with --debug and report it)"
        print(f"error: {msg.splitlines()[0] if msg else type(e).__name__}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
