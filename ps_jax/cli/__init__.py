"""Command line: ``ps-jax infer``, ``ps-jax demo``, ``ps-jax eval``, ``ps-jax export``.

Bad input (missing or unreadable files, pairs of different sizes, empty
folders, checkpoints that do not fit, an output that would replace an input,
a size over the memory estimate) ends with exit code 2 and one line
``ps-jax: error: <problem> (<file>)`` on stderr. ``infer`` and ``eval`` check
every input before the model loads. With ``--skip-bad`` bad inputs are
reported and skipped; a run that skipped any input, or whose prediction for
some pair was not finite (nothing is written for that pair), finishes its
other pairs and exits with code 3. Every output file is written atomically,
and output folders are only created when the first file is written, so a run
that fails on its first input leaves nothing behind.

Modules: ``main`` (parser, entry point), one per command (``infer``, ``demo``,
``eval``, ``export``), ``inputs`` (input discovery and reading), ``outputs``
(planned files, the overwrite check, writers), ``loading`` (the model),
``options`` (shared options), ``errors`` (the one-line error, skips, exit codes).
"""

from .errors import CLIError
from .main import build_parser, main

__all__ = ["main", "build_parser", "CLIError"]
