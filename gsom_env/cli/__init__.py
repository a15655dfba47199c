"""The ``gsom-env`` command: one small module per group of subcommands, registered in ``COMMANDS``.

    gsom-env demo
    gsom-env simulate --scenario hv_av1 --vehicles 22 --duration-s 600 --out traj.parquet
    gsom-env reconstruct traj.parquet --dx-m 30 --dt-s 30 --out cells.csv

Errors: any bad input ends in one line on stderr, ``gsom-env CMD: error: ...`` naming the file,
row, column or field and the fix, with exit code 2 and no traceback (``--debug`` shows it).
Outputs are written atomically and never over an input (:mod:`gsom_env.fileio`).

A command module defines ``configure(parser)`` and ``run(args) -> int`` pairs through
:func:`command`; :data:`MODULES` lists the modules imported to fill the registry (each keeps its
heavy imports inside the functions, so ``gsom-env --help`` stays fast).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Callable

__all__ = ["main", "COMMANDS", "command", "build_parser", "MODULES"]

Configure = Callable[[argparse.ArgumentParser], None]
Run = Callable[[argparse.Namespace], int]
COMMANDS: dict[str, tuple[Configure, Run, str]] = {}

MODULES = ("traffic", "attributes", "agents_cmds", "data", "import_pairs", "study", "convert")


def command(name: str, help: str, configure: Configure):
    """Register ``run`` as subcommand ``name`` with its argument set-up ``configure``."""

    def register(run: Run) -> Run:
        COMMANDS[name] = (configure, run, help)
        return run

    return register


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``prog: error: message (see --help)``), exit code 2."""

    def error(self, message):  # noqa: D401 - argparse API
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _load_modules() -> None:
    for mod in MODULES:
        try:
            importlib.import_module(f"{__name__}.{mod}")
        except ModuleNotFoundError as err:  # a command module not written yet
            if err.name != f"{__name__}.{mod}":
                raise


def build_parser() -> argparse.ArgumentParser:
    _load_modules()
    parser = _Parser(prog="gsom-env", description="Mixed-autonomy traffic: micro to macro.")
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)
    for name in sorted(COMMANDS, key=list(COMMANDS).index):
        configure, _, help_text = COMMANDS[name]
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.prog = f"gsom-env {name}"
        configure(p)
    return parser


def _one_line(err: BaseException) -> str:
    from ..errors import GsomError

    msg = " ".join(str(err).split()) or type(err).__name__
    if isinstance(
        err, (GsomError, ValueError, FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)
    ):
        return msg
    if isinstance(err, MemoryError):
        return "out of memory; use a smaller problem (fewer cells, envs or episodes)"
    if isinstance(err, OSError):
        return f"{err.strerror or msg}: {err.filename}" if getattr(err, "filename", None) else msg
    return f"internal error ({type(err).__name__}: {msg}); please report it with the output of --debug"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    args = build_parser().parse_args(argv)
    _, run, _ = COMMANDS[args.command]
    try:
        return int(run(args) or 0)
    except KeyboardInterrupt:
        print(f"gsom-env {args.command}: interrupted", file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except BaseException as err:  # noqa: BLE001 - every error becomes one line (see module doc)
        if debug:
            traceback.print_exc()
        print(f"gsom-env {args.command}: error: {_one_line(err)}", file=sys.stderr)
        return 2
