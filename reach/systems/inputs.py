"""The input every driver loads the same way: the controller network, checked against its system.

One home for it, so no driver reaches into another for its helpers (``file_sha256`` is
:mod:`checker.io.digest`'s, the project's one file digest). A malformed or unsupported file is
the reader's one-line :class:`InputError`; a network of the wrong shape for the system is ours.
"""
from __future__ import annotations

from checker.io.digest import file_sha256   # re-exported: the drivers' inputs in one place
from checker.errors import InputError
from checker.io.onnx_graph import Network, load_network
from reach.systems.closed_loop import ClosedLoopSystem

__all__ = ["load_controller", "file_sha256"]


def load_controller(path: str, system: ClosedLoopSystem) -> Network:
    """Load the ONNX network and check it fits the system's contract (inputs, one output)."""
    net = load_network(path)
    need = system.contract.n_inputs
    if net.n_inputs != need or net.n_outputs != 1:
        raise InputError(f"network has {net.n_inputs} inputs and {net.n_outputs} outputs; "
                         f"the {system.name} loop needs {need} inputs and 1 output", file=path,
                         fix="give the controller network of this system")
    return net


