"""The ``ps-jax`` parser and entry point: one subcommand per module of this package."""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from ..datasets import DatasetError
from ..fileio import ImageReadError
from . import demo, export, infer
from . import eval as eval_command
from .errors import EXIT_BAD_INPUT, PROG, CLIError, one_line


class _Parser(argparse.ArgumentParser):
    # one error line instead of argparse's usage dump
    def error(self, message: str):
        raise CLIError(f"{message} (see '{self.prog} --help')")


def _version() -> str:
    from .. import __version__

    return __version__


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="PromptStereo stereo matching in JAX.")
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for command in (infer, demo, eval_command, export):
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ps-jax``; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if getattr(args, "iters", None) is not None and args.iters < 1:
            raise CLIError("--iters must be at least 1")
        return args.func(args) or 0
    except CLIError as e:
        print(f"{PROG}: error: {e.line()}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (ImageReadError, DatasetError) as e:
        print(f"{PROG}: error: {one_line(e.problem)} ({e.path})", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        # e.g. an output folder that cannot be written
        where = f" ({e.filename})" if e.filename else ""
        print(f"{PROG}: error: {one_line(e.strerror or e)}{where}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
