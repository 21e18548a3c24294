"""The `graphmoglow` command: one subcommand per job, each a thin front on a Python function.

Subcommands are registered below by module; a module providing command ``name`` defines
``add_<name>_arguments(parser)`` and ``<name>_command(args) -> int | None``.  Modules are
imported only when their command runs, so ``graphmoglow --help`` stays fast.

User errors (`GraphMoGlowError`, missing files) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
from dataclasses import fields
from typing import TypeVar
import importlib
import sys

from .errors import GraphMoGlowError

T = TypeVar("T")

#: command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "prepare": ("graphmoglow.prepare", "BVH / MoGlow npz files -> prepared train/val/test windows"),
    "inspect": ("graphmoglow.prepare", "summarise a prepared data folder"),
    "train": ("graphmoglow.train", "train an MG, SMG or STMG flow"),
    "train-gap": ("graphmoglow.gap_train", "train a GapFlow, the two-sided gap-filling flow"),
    "generate": ("graphmoglow.sampling", "generate motion from seeds under a control path"),
    "reconstruct": ("graphmoglow.reconstruction.job", "fill missing markers (fill, the paper's time reversal, or map)"),
    "evaluate": ("graphmoglow.evaluate", "footstep, bone-length and marker-error metrics"),
    "nll": ("graphmoglow.evaluate", "exact negative log-likelihood of a checkpoint on a prepared split"),
    "render": ("graphmoglow.viz", "3D stick-figure GIF/MP4 and frame strips"),
    "export": ("graphmoglow.export", "write a sequence as BVH"),
    "demo": ("graphmoglow.demo", "short end-to-end run: prepare, train, generate, reconstruct, evaluate, render"),
    "reproduce": ("graphmoglow.experiment", "the paper's experiment grid and report (Tables I and II)"),
    "play": ("graphmoglow.play.server", "a local web page: steer the character live, inspect gap fills"),
}


def config_from_args(cls: type[T], args: argparse.Namespace) -> T:
    """The job config `cls` (a dataclass) from parsed arguments of the same names: how every
    command turns its arguments into the config its job function takes."""
    return cls(**{f.name: getattr(args, f.name) for f in fields(cls)})


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="graphmoglow", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, description=help_)
    return parser


def _version() -> str:
    from . import __version__

    return __version__


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    # Two passes: the first finds the command, the second parses its own arguments
    # (registered only now, so other commands' modules are never imported).
    if not argv or argv[0] in ("-h", "--help", "--version") or argv[0] not in COMMANDS:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 0
    name = argv[0]
    module_name, help_ = COMMANDS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        if e.name and e.name.startswith("graphmoglow"):
            print(f"graphmoglow: error: command {name!r} is not available in this build", file=sys.stderr)
            return 2
        raise
    sub = argparse.ArgumentParser(prog=f"graphmoglow {name}", description=help_)
    getattr(module, f"add_{name.replace('-', '_')}_arguments")(sub)
    args = sub.parse_args(argv[1:])
    try:
        code = getattr(module, f"{name.replace('-', '_')}_command")(args)
    except GraphMoGlowError as e:
        print(f"graphmoglow {name}: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as e:
        print(f"graphmoglow {name}: error: {e.strerror or e}: {e.filename}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"graphmoglow {name}: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
