"""certify's stage 1 samples sequentially (its own options), `reach run` keeps the paper's."""
from __future__ import annotations

import pytest

from reach.certify import workflow
from reach.certify.workflow import CertifyRequest, certify


class _Seen(Exception):
    """Raised by the stand-in stage 1 with the options certify gave it."""


def test_certify_stage_one_stops_its_samples_once_stable(monkeypatch, tmp_path, tiny_onnx):
    def stage(req, system, pipeline_options, reach_options, follow_verified=True):
        raise _Seen(pipeline_options)
    monkeypatch.setattr(workflow, "_analysis_stage", stage)
    with pytest.raises(_Seen) as seen:
        certify(CertifyRequest(run_dir=str(tmp_path / "run"), network_path=str(tiny_onnx),
                               grid_shape=(8, 8), progress=False))
    po = seen.value.args[0]
    assert po.sim_stop == workflow.CERTIFY_SIM_STOP > 0
    assert po.regression_stop == workflow.CERTIFY_REGRESSION_STOP > 0
    assert po.n_sims == 300 and po.n_regression == 10000       # the paper's caps stay


def test_reach_run_keeps_the_full_sampling():
    from reach.base.options import PipelineOptions

    assert PipelineOptions().sim_stop == PipelineOptions().regression_stop == 0.0
