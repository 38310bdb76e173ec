"""``checker supports --CAPABILITY``: the VNN-LIB 2.0 standard's capability questions.

Every answer is derived from the code that does the work, never kept as a second list: the
operators from the ONNX reader's tables (:mod:`checker.io.onnx_graph`), the element types from
:data:`checker.io.vnnlib2.SOUND_ELEMENT_TYPES`, the newest opset from the ONNX reference
evaluator the reader runs every node with. Cheap to import (the CLI builds its flags from
:data:`CAPABILITIES`); the answers import what they need when asked.
"""
from __future__ import annotations

from collections.abc import Callable

__all__ = ["CAPABILITIES", "supports"]


def _operators() -> list[str]:
    """Every ONNX operator the network reader converts (for all the element types reported)."""
    from checker.io.onnx_graph import SUPPORTED_OPS
    table = SUPPORTED_OPS
    return sorted(table)


def _opsets() -> list[str]:
    """Oldest opset onnxruntime guarantees (7; it re-checks every sat), newest ONNX's evaluator
    implements (it computes every node's affine map at the file's opset)."""
    import onnx
    return ["7", str(onnx.defs.onnx_opset_version())]


def _element_types() -> list[str]:
    from checker.io.vnnlib2 import SOUND_ELEMENT_TYPES
    return list(SOUND_ELEMENT_TYPES)


# flag -> (help, answer lines)
CAPABILITIES: dict[str, tuple[str, Callable[[], list[str]]]] = {
    "onnx-opset-versions": ("oldest and newest ONNX opset read", _opsets),
    "onnx-element-types": ("element types analysed soundly", _element_types),
    "onnx-operators": ("the ONNX operators the bounds handle", _operators),
    "onnx-operators-unsat-proofs": ("operators with unsat proofs (none: no proofs are written)",
                                    lambda: []),
    "vnnlib-versions": ("oldest and newest VNN-LIB version read", lambda: ["1.0", "2.0"]),
    "hidden-node-theories": ("hidden-node theories (hidden tensors as outputs of the product "
                             "graph)", lambda: ["NH", "H"]),
    "multiple-input-output-theories": ("input/output theories (several inputs and outputs per "
                                       "network, as one product graph)",
                                       lambda: ["SIO", "MIO"]),
    "multiple-network-theories": ("several-network theories (any number, as one product "
                                  "graph)", lambda: ["SNET", "MENET", "MINET", "MNET"]),
    "multiple-node-comparison-theories": ("node-comparison theories (inputs and outputs mixed "
                                          "in one term)", lambda: ["SNC", "MNC"]),
    "arithmetic-complexity-theories": ("arithmetic theories (linear terms)",
                                       lambda: ["BND", "OUTC", "LIN"]),
    "optimised-disjunctive-reasoning": ("false: disjunctions are expanded to DNF",
                                        lambda: ["false"]),
    "serialise-assignments": ("false: assignments are printed on stdout", lambda: ["false"]),
    "unsat-proofs": ("false: no unsat proofs", lambda: ["false"]),
}


def supports(capability: str) -> list[str]:
    """The answer lines of ``supports --CAPABILITY``."""
    return CAPABILITIES[capability][1]()
