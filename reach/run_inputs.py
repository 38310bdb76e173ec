"""The inputs every driver loads the same way: the registered system, the controller network.

One home for them, so no driver reaches into another for its helpers (``file_sha256`` is
:mod:`checker.io.digest`'s, the project's one file digest).
"""
from __future__ import annotations

from checker.errors import InputError as CheckerInputError
from checker.io.digest import file_sha256   # re-exported: the drivers' inputs in one place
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
    from checker.io.onnx_precheck import precheck_onnx
    try:
        precheck_onnx(path)             # an unknown opset or inf weights: never simulated
        net = load_network(path)
    except CheckerInputError as exc:
        raise InputError(exc.message, file=exc.file, where=exc.where, fix=exc.fix) from None
    need = system.contract.n_inputs
    if net.n_inputs != need or net.n_outputs != 1:
        raise InputError(f"network has {net.n_inputs} inputs and {net.n_outputs} outputs; "
                         f"the {system.name} loop needs {need} inputs and 1 output", file=path,
                         fix="give the controller network of this system")
    return net


