"""The ``dlsm`` command line.

Each subcommand lives in the module that holds what it runs; that module exposes
``add_arguments(parser)`` and ``run(args) -> int``. This file only wires them together and turns
:class:`dlsm.errors.InputError` into a one-line message with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "fit": ("dlsm.material.commands", "fit Duncan-Chang parameters to triaxial curves (CSV)"),
    "predict": ("dlsm.material.commands", "predict drained triaxial curves from fitted parameters"),
    "lattice": ("dlsm.lattice_commands", "build a scene's lattice, report its quality, render it"),
    "run": ("verification.problem_run", "run a problem file (TOML) by the DLSM, and with --fem by the FEM"),
    "bench": ("dlsm.bench", "time the DC-DLSM step against a plain central-spring step"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for any bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (start-up stays quick)."""
    parser = _Parser(prog="dlsm", description="DC-DLSM: Duncan-Chang fitted from triaxial curves, run in the distinct lattice spring model")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module = importlib.import_module(module_name)
            getattr(module, f"add_{name}_arguments")(p)
            p.set_defaults(_run=getattr(module, f"run_{name}"))
    return parser


def main(argv: list[str] | None = None) -> int:
    from dlsm.errors import InputError

    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command if command in COMMANDS else None).parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"dlsm {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"dlsm {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (``dlsm fit ... | head``): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # Python's flush at exit would raise again
        return 128 + 13  # as a shell reports SIGPIPE


if __name__ == "__main__":
    sys.exit(main())
