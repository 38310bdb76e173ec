"""The built-in checker's runs of a tiered calibration: one probe instance written and timed,
a counterexample or witness replayed with onnxruntime, every run kept in a JSON-lines cache
keyed by the instance's numbers (:mod:`vnngen.tiers` decides which instances to run)."""
from __future__ import annotations

import json
import os
import resource
import time

import numpy as np

from checker.errors import InputError
from vnngen import _portable

__all__ = ["CalibrationCache", "run_probe", "replay_witness", "instance_key"]


def instance_key(num: dict) -> str:
    """Cache key: the numbers that fix the instance file (box, lb, w, thresholds)."""
    return json.dumps([num["box"], num["lb32"], num["w32"], num["c0"], num["c1"]])


class CalibrationCache:
    """JSON lines of checker runs, keyed by the instance's numbers; appended one run at a time
    (a killed calibration keeps every finished run)."""

    def __init__(self, path: str, read_only: bool = False) -> None:
        self.path = path
        self.read_only = read_only
        self.rows: dict[str, dict] = {}
        if os.path.isfile(path):
            with open(path, encoding="utf-8") as fh:
                for n, line in enumerate(fh, start=1):
                    if not line.strip():
                        continue
                    try:
                        row = json.loads(line)
                        self.rows[row["key"]] = row
                    except (ValueError, KeyError, TypeError):
                        raise InputError("not a calibration record", file=path, where=str(n),
                                         fix="delete the line (it is recomputed)") from None

    def get(self, key: str) -> dict | None:
        return self.rows.get(key)

    def put(self, row: dict) -> None:
        self.rows[row["key"]] = row
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            os.fsync(fh.fileno())


def _cpu_seconds() -> float:
    """User + system CPU of this process and its waited-for children (the checker's MILP)."""
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def run_probe(layers, num: dict, timeout_s: float, tmp: str) -> dict:
    """Write the probe instance, run the built-in checker on it, replay a counterexample with
    onnxruntime; the record (verdict, wall and CPU seconds, load average, counterexample)."""
    import onnx

    from vnngen.calibration import check_instance
    from vnngen.network import run_onnx
    net = _portable.portable_model(list(layers), num["lb32"], num["w32"])
    onnx_path, prop_path = os.path.join(tmp, "probe.onnx"), os.path.join(tmp, "probe.vnnlib")
    onnx.save(net, onnx_path)
    with open(prop_path, "w", encoding="utf-8") as fh:
        fh.write(_portable.vnnlib_text(num["box"], num["c0"], num["c1"]))
    load0, cpu0, t0 = os.getloadavg()[0], _cpu_seconds(), time.perf_counter()
    verdict, _, cex = check_instance(onnx_path, prop_path, timeout_s)
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    row = {"verdict": verdict, "seconds": round(wall, 2), "cpu_seconds": round(cpu, 2),
           "load": round((load0 + os.getloadavg()[0]) / 2, 2), "timeout_s": timeout_s}
    if verdict == "sat":
        x = np.asarray(cex[0], dtype=np.float64)
        y = run_onnx(net, x[None, :])[0]
        row["counterexample"] = x.tolist()
        row["ort_slack"] = float(max(y[0] - num["c0"], y[1] - num["c1"]))
    return row


def replay_witness(layers, num: dict, x) -> float:
    """onnxruntime's Y on the published network at ``x`` (clipped into the box, float32):
    how far it exceeds the nearer threshold (> 0: violates)."""
    from vnngen.network import run_onnx
    net = _portable.portable_model(list(layers), num["lb32"], num["w32"])
    box = np.asarray(num["box"], dtype=np.float64)
    x = np.clip(np.asarray(x, np.float64).astype(np.float32).astype(np.float64),
                box[:, 0], box[:, 1])
    y = run_onnx(net, x[None, :])[0]
    return float(max(y[0] - num["c0"], y[1] - num["c1"]))
