"""The `reach` command: one parser (:mod:`.main`) and the subcommands' front ends.

    main       the entry point, `run`/`show`/`summary`/`certify`, the error boundary
    verify     `reach verify`
    refine     `reach refine-list`
    property   `reach property`
    report     `reach table|plot|report|gap|bounds-check|bounds-compare`
"""
from __future__ import annotations

from reach.cli.main import default_run_dir, main, parse_hz

__all__ = ["default_run_dir", "main", "parse_hz"]
