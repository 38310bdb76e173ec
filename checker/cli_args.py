"""argparse with one-line usage errors, shared by the ``checker``, ``reach`` and ``vnngen`` CLIs.

Why: argparse prints the whole usage block before its error, so a mistyped flag is several
lines on stderr; the project's promise is one line (what, and a fix) with exit status 2.
``--help`` is unchanged.
"""
from __future__ import annotations

import argparse
from typing import NoReturn

__all__ = ["OneLineParser"]


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are ``prog: error: message (fix: ...)``."""

    def error(self, message: str) -> NoReturn:
        """One line on stderr, exit status 2."""
        self.exit(2, f"{self.prog}: error: {message} (fix: see `{self.prog} --help`)\n")

    def add_subparsers(self, **kwargs):  # type: ignore[override]
        kwargs.setdefault("parser_class", OneLineParser)
        return super().add_subparsers(**kwargs)

