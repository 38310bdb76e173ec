"""A rerun of ``reach run`` into a folder made with other options: say what differs, ask first.

Why: cells are kept per options hash, so a rerun with one mistyped ``--seed`` (or a forgotten
``--network``) silently computes its cells under a new hash and turns every other stored cell
"stale" (hours of work no longer counted). A run store that already holds cells of another
hash is therefore refused unless the caller passes ``--recompute``; the message names each
option that differs, old and new value, and how many stored cells would go stale.

Pure function of two metadata dicts (no store, no numpy), called by the run drivers right after
they open the store and before they write anything.
"""
from __future__ import annotations

from typing import Any

from checker.errors import InputError

__all__ = ["OtherOptions", "check_rerun", "differences"]

class OtherOptions(InputError):
    """The refusal of :func:`check_rerun` (a front end that chains drivers, such as ``reach
    certify``, catches it to give its own fix)."""


_FLAG = {"network_sha256": "--network (file content)", "network": "--network",
         "control_bounds_mode": "--control-bounds", "fixed_frequency.hz": "--hz",
         "control_bounds.mode": "--control-bounds",
         "control_bounds.samples_per_cell": "--cb-samples",
         "control_bounds.tolerance_deg": "--cb-tolerance",
         "control_bounds.max_boxes_per_cell": "--cb-max-boxes",
         "control_bounds.stuck_splits": "--cb-stuck-splits",
         "control_bounds.block_side": "--cb-block-side",
         "control_bounds.alpha_leaves": "--cb-alpha-leaves",
         "control_bounds.alpha_steps": "--cb-alpha-steps",
         "control_bounds.float_safety": "--cb-float-safety"}


def _flat(meta: dict) -> dict[str, Any]:
    """Option name -> value over the metadata parts that make the options hash."""
    out: dict[str, Any] = {}
    for key in ("network", "network_sha256", "hz", "control_bounds_mode"):
        if key in meta:
            out[key] = meta[key]
    for part in ("options", "reach_options"):
        for name, v in _walk(meta.get(part) or {}, "reach_" if part == "reach_options" else ""):
            out[name] = v
    return out


def _walk(d: dict, prefix: str):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _walk(v, f"{prefix}{k}.")
        else:
            yield prefix + k, v


def _flag(name: str) -> str:
    """The command-line spelling of an option name (best effort: shown to the user)."""
    if name in _FLAG:
        return _FLAG[name]
    return "--" + name.split(".")[-1].replace("_", "-") if "." in name else \
        "--" + name.replace("_", "-")


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 24 else text[:12] + "..." + text[-8:]


def differences(old: dict, new: dict) -> list[str]:
    """'--seed 0 -> 5' for every option whose value differs between two runs' metadata."""
    a, b = _flat(old), _flat(new)
    out = []
    for name in sorted(set(a) | set(b)):
        if name == "network" and a.get("network_sha256") == b.get("network_sha256"):
            continue                      # the same file moved: not a different network
        if a.get(name, "(default)") != b.get(name, "(default)"):
            out.append(f"{_flag(name)} {_show(a.get(name, '(unset)'))} -> "
                       f"{_show(b.get(name, '(unset)'))}")
    return out


def check_rerun(old: dict, new: dict, stored_other: int, recompute: bool, path: str) -> None:
    """InputError when ``stored_other`` cells were made with other options and not recompute."""
    if recompute or stored_other == 0 or old.get("options_hash") in (None,
                                                                     new.get("options_hash")):
        return
    diff = differences(old, new) or ["options that do not show in the metadata"]
    more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
    raise OtherOptions(f"this run was made with other options ({'; '.join(diff[:3])}{more}); "
                       f"running on would leave its {stored_other} stored cell(s) stale",
                       file=path, fix="repeat the run's options to resume it, pass --recompute "
                       "to recompute with the new ones, or choose another --out")
