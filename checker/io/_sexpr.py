"""S-expression reader for VNN-LIB: tokens with positions, nesting without recursion.

What it does: turns VNN-LIB text into :class:`SList` / :class:`SAtom` trees that remember their
byte offset, so every later error can name the line and column (:meth:`Source.where`). Comments
run from ``;`` to the end of the line; whitespace (newlines included) may appear anywhere between
tokens. A bracket group written right after an atom (``X[0,3]``, ``Real [28,28]``) is glued to
that atom, which is how VNN-LIB 2.0 spells tensor elements and shapes. Nesting is handled with an
explicit stack, so ``and``/``or`` may be nested to any depth (no Python recursion limit); the
generic :func:`fold` evaluates a tree bottom-up the same way.

Nothing here is numerical, so there is nothing to round: the reader either reproduces the text's
structure exactly or raises :class:`InputError` with the place and a fix.
"""
from __future__ import annotations

import bisect
import re
from collections.abc import Callable, Sequence
from typing import TypeVar

from checker.errors import InputError, token

__all__ = ["SAtom", "SList", "Source", "read_sexprs", "fold"]

T = TypeVar("T")

_TOKEN = re.compile(r"""
    (?P<comment>;[^\n]*)
  | (?P<open>\()
  | (?P<close>\))
  | (?P<string>"(?:[^"\\\n]|\\.)*")
  | (?P<bracket>\[[^\]\n();]*\])
  | (?P<atom>[^\s()\[\];"]+)
  | (?P<bad>\S)
""", re.VERBOSE)


class SAtom:
    """A symbol, number or string token."""

    __slots__ = ("text", "pos")

    def __init__(self, text: str, pos: int) -> None:
        self.text, self.pos = text, pos

    def __repr__(self) -> str:
        return f"SAtom({self.text!r})"


class SList:
    """A parenthesised list of items."""

    __slots__ = ("items", "pos", "head")

    def __init__(self, items: tuple[SAtom | SList, ...], pos: int) -> None:
        self.items, self.pos = items, pos
        # the text of the first item when it is an atom (the operator), else None
        self.head: str | None = (items[0].text if items and isinstance(items[0], SAtom)
                                 else None)

    def __repr__(self) -> str:
        return f"SList({list(self.items)!r})"


class Source:
    """The text of one file, its name, and offset -> line:column mapping for messages."""

    def __init__(self, text: str, name: str) -> None:
        self.text, self.name = text, name
        self._line_starts = [0] + [m.end() for m in re.finditer(r"\n", text)]

    def where(self, pos: int) -> str:
        """`line:column`, both 1-based."""
        line = bisect.bisect_right(self._line_starts, pos)
        return f"{line}:{pos - self._line_starts[line - 1] + 1}"

    def line_start(self, line: int) -> int:
        """Offset of the first character of a 1-based line (clamped to the file)."""
        return self._line_starts[min(max(line, 1), len(self._line_starts)) - 1]

    def error(self, pos: int | None, message: str, fix: str) -> InputError:
        """An InputError at `pos` of this file."""
        return InputError(message, file=self.name, where=None if pos is None else self.where(pos),
                          fix=fix)


def read_sexprs(src: Source) -> list[SList]:
    """All top-level forms of the file; every one must be a parenthesised list."""
    stack: list[list[SAtom | SList]] = [[]]
    opened: list[int] = []
    for m in _TOKEN.finditer(src.text):
        kind, pos = m.lastgroup, m.start()
        if kind == "comment":
            continue
        if kind == "open":
            stack.append([])
            opened.append(pos)
        elif kind == "close":
            if not opened:
                raise src.error(pos, "unmatched ')'", "remove it or add the missing '('")
            items = stack.pop()
            stack[-1].append(SList(tuple(items), opened.pop()))
        elif kind == "bracket":
            prev = stack[-1][-1] if stack[-1] else None
            if not isinstance(prev, SAtom) or prev.text.startswith('"'):
                raise src.error(pos, f"'{m.group()}' does not follow a name",
                                "brackets index a tensor, as in X[0] or Real [4]")
            stack[-1][-1] = SAtom(prev.text + re.sub(r"\s+", "", m.group()), prev.pos)
        elif kind in ("atom", "string"):
            stack[-1].append(SAtom(m.group(), pos))
        else:
            what = {'"': "an unterminated string", "[": "an unterminated '['",
                    "]": "an unmatched ']'"}.get(m.group(),
                                                 f"unexpected character {token(m.group())}")
            raise src.error(pos, what, "VNN-LIB is made of (...) forms, names and numbers")
    if opened:
        raise src.error(opened[-1], "'(' is never closed", "add the missing ')'")
    for item in stack[0]:
        if isinstance(item, SAtom):
            raise src.error(item.pos, f"stray token {token(item.text)} outside any (...) form",
                            "every top-level statement is a form like (assert ...)")
    return stack[0]  # type: ignore[return-value]


def fold(root: SAtom | SList, children: Callable[[SAtom | SList], Sequence[SAtom | SList]],
         combine: Callable[[SAtom | SList, list[T]], T]) -> T:
    """Bottom-up evaluation without recursion: combine(node, values of children(node))."""
    out: list[T] = []
    todo: list[tuple[SAtom | SList, int]] = [(root, -1)]
    while todo:
        node, n_kids = todo.pop()
        if n_kids < 0:
            kids = children(node)
            todo.append((node, len(kids)))
            todo.extend((k, -1) for k in reversed(kids))
        else:
            vals = out[len(out) - n_kids:] if n_kids else []
            del out[len(out) - n_kids:]
            out.append(combine(node, vals))
    return out[0]
