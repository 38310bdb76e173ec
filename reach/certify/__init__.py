"""`reach certify`: the certified analysis, the passes chained as stages (:mod:`.workflow`)."""
from __future__ import annotations

from reach.certify.workflow import (BOUNDS_DIR, CELLS_ALL, CELLS_REACHABLE, LOOSE_DIR,
                                    REFINED_DIR, CertifyOptions, CertifyRequest, StageReport,
                                    bounds_dir_name, certify, run_defaults)

__all__ = ["BOUNDS_DIR", "CELLS_ALL", "CELLS_REACHABLE", "LOOSE_DIR", "REFINED_DIR",
           "CertifyOptions", "CertifyRequest", "StageReport", "bounds_dir_name", "certify",
           "run_defaults", "workflow"]
