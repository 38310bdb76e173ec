"""The inputs every driver loads the same way: the registered system, the controller network.

One home for them, so no driver reaches into another for its helpers.
"""
from __future__ import annotations

import hashlib

from checker.errors import InputError as CheckerInputError
from checker.io.onnx_graph import Network, load_network
from reach.errors import InputError
from reach.systems import SYSTEMS
from reach.systems.closed_loop import ClosedLoopSystem

__all__ = ["build_system", "load_controller", "file_sha256"]


def build_system(name: str, grid_shape: tuple[int, ...]) -> ClosedLoopSystem:
    """The registered system ``name`` on a grid of ``grid_shape`` cells."""
    if name not in SYSTEMS:
        raise InputError(f"unknown system {name!r}", where="--system",
                         fix="one of " + ", ".join(sorted(SYSTEMS)))
    return SYSTEMS[name](tuple(grid_shape))


def load_controller(path: str, system: ClosedLoopSystem) -> Network:
    """Load the ONNX network and check it fits the system's contract (inputs, one output)."""
    try:
        net = load_network(path)
    except CheckerInputError as exc:
        raise InputError(exc.message, file=exc.file, where=exc.where, fix=exc.fix) from None
    need = system.contract.n_inputs
    if net.n_inputs != need or net.n_outputs != 1:
        raise InputError(f"network has {net.n_inputs} inputs and {net.n_outputs} outputs; "
                         f"the {system.name} loop needs {need} inputs and 1 output", file=path,
                         fix="give the controller network of this system")
    return net


def file_sha256(path: str) -> str:
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
