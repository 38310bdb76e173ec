"""argparse pieces shared by the ``checker``, ``reach`` and ``vnngen`` CLIs.

:class:`OneLineParser`: argparse prints the whole usage block before its error, so a mistyped
flag is several lines on stderr; the project's promise is one line (what, and a fix) with exit
status 2. ``--help`` is unchanged.

:class:`PrintAction`: a global option that prints one line and exits 0 (``--name``,
``--version`` of the VNN-LIB 2.0 solver interface); the line is computed when asked.

:func:`add_executor_flags`: ``--workers N`` and ``--scheduler ADDRESS|local:N``, the same two
flags on every command that fans out on the run layer (:mod:`checker.runner`).
"""
from __future__ import annotations

import argparse
from typing import NoReturn

__all__ = ["OneLineParser", "PrintAction", "add_executor_flags"]


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are ``prog: error: message (fix: ...)``."""

    def error(self, message: str) -> NoReturn:
        """One line on stderr, exit status 2."""
        self.exit(2, f"{self.prog}: error: {message} (fix: see `{self.prog} --help`)\n")

    def add_subparsers(self, **kwargs):  # type: ignore[override]
        kwargs.setdefault("parser_class", OneLineParser)
        return super().add_subparsers(**kwargs)


class PrintAction(argparse.Action):
    """``--flag``: print ``text()`` and exit 0, before any required argument is checked."""

    def __init__(self, option_strings, dest, text, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)
        self.text = text

    def __call__(self, parser, namespace, values, option_string=None):
        print(self.text())
        parser.exit(0)


def add_executor_flags(p: argparse.ArgumentParser, workers_default: str = "all cores",
                       unit: str = "cells", store: str = "the store") -> None:
    """--workers and --scheduler: where the work runs (see checker.runner). Either one: a
    cluster's size is its own (local:N), so a --workers beside it would be ignored."""
    p = p.add_mutually_exclusive_group()
    p.add_argument("--workers", type=int, default=None,
                   help=f"local worker processes (default: {workers_default})")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help=f"run the {unit} on a Dask cluster instead: a scheduler address "
                   "(tcp://HOST:8786) or local:N for a LocalCluster of N workers; "
                   f"{store} stays here, this process writes it (README: running on a cluster)")
