"""VNN-COMP tool interface of the checker (``install_tool.sh``, ``prepare_instance.sh``,
``run_instance.sh`` in this folder; the Python side in :mod:`checker.vnncomp.adaptor`)."""
from checker.vnncomp.adaptor import format_result, prepare, run, write_result

__all__ = ["format_result", "prepare", "run", "write_result"]
