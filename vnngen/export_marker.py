"""The marker file that makes a folder replaceable by ``vnngen export --force``.

Why: ``--force`` deletes the old DIR. It must never delete a folder the user made, or a file the
user added to an export. So every export writes ``DIR/.vnngen-export.json`` listing every file
it wrote (paths relative to DIR), and ``--force`` replaces DIR only when that marker is present,
is ours, and DIR holds exactly the files it lists (no file added, none a link or a folder where
a file was). Anything else is refused with the reason and what to do.
"""
from __future__ import annotations

import json
import os

from checker.errors import InputError

__all__ = ["MARKER", "FORMAT", "write_marker", "check_replaceable"]

MARKER = ".vnngen-export.json"
FORMAT = "nncs-conformance/vnngen-export/1"
_FIX = "remove it yourself if it is really to go, or choose another --out"


def _files(folder: str) -> list[str]:
    """Every non-folder entry under folder (links included, not followed), relative, sorted."""
    out = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        rel = os.path.relpath(root, folder)
        for name in files + [d for d in dirs if os.path.islink(os.path.join(root, d))]:
            out.append(os.path.normpath(os.path.join(rel, name)))
    return sorted(p for p in out if p != MARKER)


def write_marker(folder: str) -> None:
    """Record the files of a finished export (call last, before the folder is placed)."""
    with open(os.path.join(folder, MARKER), "w", encoding="utf-8") as fh:
        json.dump({"format": FORMAT, "files": _files(folder)}, fh, indent=0)


def check_replaceable(out_dir: str) -> None:
    """InputError unless out_dir is an unchanged folder written by ``vnngen export``."""
    if os.path.islink(out_dir) or not os.path.isdir(out_dir):
        raise InputError("--force replaces only a folder written by vnngen export, and this is "
                         "not a folder", file=out_dir, fix=_FIX)
    path = os.path.join(out_dir, MARKER)
    try:
        with open(path, encoding="utf-8") as fh:
            marker = json.load(fh)
    except FileNotFoundError:
        raise InputError(f"--force replaces only a folder written by vnngen export, and this one "
                         f"has no {MARKER}", file=out_dir, fix=_FIX) from None
    except (OSError, ValueError, RecursionError) as exc:
        raise InputError(f"unreadable export marker ({type(exc).__name__})", file=path,
                         fix=_FIX) from None
    if not isinstance(marker, dict) or marker.get("format") != FORMAT or \
            not isinstance(marker.get("files"), list):
        raise InputError("not an export marker of this version", file=path, fix=_FIX)
    extra = sorted(set(_files(out_dir)) - set(marker["files"]))
    if extra:
        more = f" and {len(extra) - 1} more" if len(extra) > 1 else ""
        raise InputError(f"holds {extra[0]!r}{more}, which vnngen export did not write; "
                         "--force would delete it", file=out_dir,
                         fix="move that file out of the folder, or choose another --out")
