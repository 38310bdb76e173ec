"""checker: a complete verifier for VNN-COMP instances of ReLU networks.

Library use::

    from checker import load_network, read_vnnlib, verify, VerifyOptions
    result = verify(load_network("net.onnx"), read_vnnlib("prop.vnnlib"), VerifyOptions())

Shell use: ``checker verify``, ``checker batch`` (:mod:`checker.cli`) and the VNN-COMP scripts in
``checker/vnncomp/``. The names below are loaded on first access (PEP 562), so ``import checker``
stays as cheap as the CLI's start-up needs (one process per VNN-COMP instance).
"""
from __future__ import annotations

import importlib

__all__ = [
    "Disjunct", "InputError", "Network", "NncsError", "Query", "SolverError",
    "SoundnessViolation", "Spec", "Verdict", "VerifyOptions", "VerifyResult", "check_sizes",
    "load_network", "parse_vnnlib", "read_vnnlib", "verify",
]

_WHERE = {
    "Disjunct": "checker.spec", "Query": "checker.spec", "Spec": "checker.spec",
    "Verdict": "checker.spec", "InputError": "checker.errors", "NncsError": "checker.errors",
    "SolverError": "checker.errors", "SoundnessViolation": "checker.errors",
    "Network": "checker.io.onnx_graph", "load_network": "checker.io.onnx_graph",
    "check_sizes": "checker.io.vnnlib", "parse_vnnlib": "checker.io.vnnlib",
    "read_vnnlib": "checker.io.vnnlib", "VerifyOptions": "checker.options",
    "VerifyResult": "checker.verify", "verify": "checker.verify",
}


def __getattr__(name: str):
    """Import a public name's module on first access."""
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'checker' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
