"""Converted-network cache: ONNX bytes -> the affine/ReLU DAG (:class:`Network`) as ``.npz``.

Why: a VNN-COMP run starts one process per instance, and converting the ONNX file costs
``import onnx`` (~0.9 s here) plus the probing of every node (~0.6 s for the 2024 TaxiNet
networks). ``prepare_instance.sh`` (untimed in the competition) converts once and stores the
result; ``run_instance.sh`` then needs only numpy to load it.

Why it cannot serve a stale or foreign network: the cache file is named by the SHA-256 of the
ONNX file's bytes *and* of everything the conversion depends on (the converter's source
``checker/io/onnx_graph.py``, the installed onnx and numpy versions), and the key is recomputed
from the file on every load. The arrays are stored and read back bit for bit (float64, no
pickle). The Network keeps the original path, so counterexamples are still confirmed by
onnxruntime on the original file.
"""
from __future__ import annotations

import glob
import hashlib
import importlib.util
import json
import os
import tempfile

import numpy as np

__all__ = ["cache_dir", "cache_key", "load_cached", "store", "load_network_cached"]

_FORMAT = 1


def cache_dir() -> str:
    """$CHECKER_CACHE_DIR, else $XDG_CACHE_HOME/nncs-checker, else ~/.cache/nncs-checker."""
    env = os.environ.get("CHECKER_CACHE_DIR")
    if env:
        return env
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "nncs-checker")


def cache_key(onnx_path: str) -> str:
    """SHA-256 over the file's bytes, the converter's source and the onnx/numpy versions."""
    h = hashlib.sha256()
    with open(onnx_path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    with open(_converter_source(), "rb") as fh:
        h.update(fh.read())
    h.update(f"numpy={np.__version__};onnx={_onnx_version()};".encode())
    h.update(f"format={_FORMAT}".encode())
    return h.hexdigest()


def _onnx_version() -> str:
    """The installed onnx version from its dist-info folder name, without `import onnx`."""
    spec = importlib.util.find_spec("onnx")
    if spec is None or not spec.origin:
        return "absent"
    site = os.path.dirname(os.path.dirname(spec.origin))
    found = sorted(glob.glob(os.path.join(site, "onnx-*.dist-info")))
    if found:
        return os.path.basename(found[-1])
    from importlib import metadata
    return metadata.version("onnx")


def _converter_source() -> str:
    """Path of checker/io/onnx_graph.py (importing it no longer imports onnx)."""
    import checker.io.onnx_graph as converter
    return converter.__file__


def _path_for(key: str) -> str:
    """The cache file of a key."""
    return os.path.join(cache_dir(), f"{key}.npz")


def store(network, key: str) -> str:
    """Write the network's arrays under key (temp file + os.replace); the cache file path."""
    from checker.io.onnx_graph import Affine, Relu
    arrays: dict[str, np.ndarray] = {}
    nodes = []
    for k, n in enumerate(network.nodes):
        if n is None:
            nodes.append(["input"])
        elif isinstance(n, Relu):
            nodes.append(["relu", n.parent, n.size])
        elif isinstance(n, Affine):
            nodes.append(["affine", list(n.parents)])
            arrays[f"b{k}"] = n.bias
            for j, w in enumerate(n.weights):
                arrays[f"w{k}_{j}"] = w
        else:
            raise TypeError(f"unknown node type {type(n).__name__}")
    meta = {"n_inputs": network.n_inputs, "nodes": nodes, "input_name": network.input_name,
            "output_name": network.output_name, "input_shape": list(network.input_shape),
            "output_shape": list(network.output_shape), "format": _FORMAT}
    arrays["meta"] = np.array(json.dumps(meta))
    os.makedirs(cache_dir(), exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=cache_dir(), suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, _path_for(key))
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return _path_for(key)


def load_cached(onnx_path: str, key: str | None = None):
    """The cached Network of this exact file, or None when there is no (valid) entry."""
    key = key or cache_key(onnx_path)
    path = _path_for(key)
    if not os.path.exists(path):
        return None
    from checker.io.onnx_graph import Affine, Network, Relu
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            nodes: list = []
            for k, spec in enumerate(meta["nodes"]):
                if spec[0] == "input":
                    nodes.append(None)
                elif spec[0] == "relu":
                    nodes.append(Relu(int(spec[1]), int(spec[2])))
                else:
                    nodes.append(Affine([int(p) for p in spec[1]],
                                        [z[f"w{k}_{j}"] for j in range(len(spec[1]))], z[f"b{k}"]))
    except (OSError, KeyError, ValueError, json.JSONDecodeError):
        return None                      # a damaged entry is ignored and rebuilt
    return Network(int(meta["n_inputs"]), nodes, meta["input_name"], meta["output_name"],
                   tuple(meta["input_shape"]), tuple(meta["output_shape"]), onnx_path)


def load_network_cached(onnx_path: str, *, write: bool = True):
    """Network from the cache when present, else converted from ONNX (and cached if `write`)."""
    if not os.path.isfile(onnx_path):
        from checker.errors import InputError
        raise InputError("file not found", file=onnx_path, fix="check the path of the ONNX network")
    key = cache_key(onnx_path)
    net = load_cached(onnx_path, key)
    if net is None:
        from checker.io.onnx_graph import load_network
        net = load_network(onnx_path)
        if write:
            try:
                store(net, key)
            except OSError:
                pass                     # an unwritable cache only costs time
    return net
