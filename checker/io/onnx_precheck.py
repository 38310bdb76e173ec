"""What an ONNX file must be before it is converted: an opset this project runs, finite weights.

Why up front: the converter evaluates nodes with ONNX's reference evaluator, which runs a node
of an opset it does not know with the newest semantics it has, and a ``sat`` is confirmed by
onnxruntime, which refuses such a file. A network of an unknown opset (a typo such as 99, or a
file from a newer exporter) would so be answered ``unsat`` from semantics the file may not have,
or end in onnxruntime's traceback. :func:`precheck_onnx` refuses it in one line first; every
entry point that reads a user's network calls it (``checker verify | batch``, the VNN-COMP
adaptor, ``vnngen export``, ``reach run``). It also refuses NaN or infinite initializers
(naming the first), before the reference evaluator probes a node with them and prints numpy's
RuntimeWarning above the loader's own error.

Supported: opsets 1 .. the newest that both the installed ``onnx`` and ``onnxruntime`` know
(onnxruntime's limit is probed once per process with a one-node model, only for opsets above
:data:`_ALWAYS_KNOWN`). A file this reader cannot parse is left to the network loader, whose
one-line error names what is wrong with it.
"""
from __future__ import annotations

import functools
import gzip
import os

from checker.errors import InputError

__all__ = ["precheck_onnx", "read_onnx_bytes", "supported_opset", "MAX_ONNX_BYTES"]

_ALWAYS_KNOWN = 17                 # every onnx / onnxruntime this project pins runs these
# protobuf cannot parse a message over 2 GiB: a .onnx.gz that inflates beyond that is refused
# while it is read, not after it filled the memory (a gzip bomb)
MAX_ONNX_BYTES = 2 ** 31 - 1


def read_onnx_bytes(path: str, limit: int = MAX_ONNX_BYTES) -> bytes:
    """The bytes of an ONNX file, inflated if it is ``.gz``; InputError past ``limit`` bytes."""
    if not path.endswith(".gz"):
        with open(path, "rb") as fh:
            return fh.read()
    parts, total = [], 0
    with gzip.open(path, "rb") as fh:
        while chunk := fh.read(1 << 24):
            total += len(chunk)
            if total > limit:
                raise InputError(f"inflates to more than {limit} bytes (no ONNX model is that "
                                 "large)", file=path, fix="give the network's .onnx file, or "
                                 "a gzip of one")
            parts.append(chunk)
    return b"".join(parts)


@functools.lru_cache(maxsize=None)
def _onnxruntime_runs(version: int) -> bool:
    """Whether onnxruntime loads a one-node model of the default domain at ``version``."""
    import onnxruntime as ort
    from onnx import TensorProto, helper

    opset = [helper.make_opsetid("", version)]
    try:
        ir_version = helper.find_min_ir_version_for(opset)
    except ValueError:              # an opset the installed onnx does not know
        return False
    g = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "probe",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    model = helper.make_model(g, opset_imports=opset,
                              ir_version=ir_version)
    so = ort.SessionOptions()
    so.log_severity_level = 4
    try:
        ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    except Exception:   # onnxruntime raises its own Fail / InvalidGraph types
        return False
    return True


@functools.lru_cache(maxsize=64)
def _file_facts(real: str, mtime_ns: int, size: int) -> tuple[int | None, str | None]:
    """(the default-domain opset the file imports, the name of its first non-finite float
    initializer); (None, None) when it does not parse. Memoised per file version, so a batch of
    many properties of one network parses it once."""
    import numpy as np
    import onnx
    from onnx import numpy_helper

    try:
        model = onnx.load_model_from_string(read_onnx_bytes(real))
    except InputError:
        raise
    except Exception:               # OSError, and protobuf's several types on garbage
        return None, None
    versions = [int(o.version) for o in model.opset_import if o.domain in ("", "ai.onnx")]
    bad = None
    for init in model.graph.initializer:
        try:
            arr = numpy_helper.to_array(init)
        except Exception:           # a damaged tensor: the loader names it
            continue
        if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
            bad = init.name or "?"
            break
    return (max(versions) if versions else None), bad


def supported_opset() -> int:
    """The newest default-domain opset that both onnx and onnxruntime run here."""
    import onnx

    top = onnx.defs.onnx_opset_version()
    while top > _ALWAYS_KNOWN and not _onnxruntime_runs(top):
        top -= 1
    return top


def precheck_onnx(path: str) -> None:
    """InputError naming ``path`` when its model imports a default-domain opset this project
    cannot run, or holds a NaN or infinite initializer; nothing when it is fine (or when the
    file does not parse: the loader says why)."""
    import onnx

    try:
        st = os.stat(path)
    except OSError:
        return                      # missing, a folder, permissions: the loader's one line
    v, bad = _file_facts(os.path.realpath(path), st.st_mtime_ns, st.st_size)
    if v is not None and (v < 1 or (v > _ALWAYS_KNOWN and (v > onnx.defs.onnx_opset_version()
                                                          or not _onnxruntime_runs(v)))):
        top = supported_opset()
        raise InputError(f"ONNX opset {v} is not supported (this checker and onnxruntime run "
                         f"opsets 1 to {top})", file=os.fspath(path),
                         fix=f"export the network at an opset <= {top}, e.g. "
                         "torch.onnx.export(..., opset_version=17)")
    if bad is not None:
        raise InputError(f"NaN or infinite weights (initializer {bad[:40]!r})",
                         file=os.fspath(path), fix="re-export the network; weights must be finite")
