"""The embedded default TaxiNet-like controller, trained by the project itself.

``default_network_path()`` is the shipped ONNX file with the paper's contract: input
[z1, z2, p/6.36615, θ/17.247995] (shape [1, 4], latents z ∈ [-0.8, 0.8]²), output φ [deg]
(shape [1, 1]), a ReLU MLP 4-64-64-64-64-16-8-8-2 followed by the gain [[-0.74], [-0.44]].
How it is made: ``reach/default_net/train.py`` (``python -m reach.default_net.train``); its
provenance is in the file's ONNX metadata and in ``provenance.json`` beside it.

Importing this package pulls in neither torch nor onnx.
"""
from __future__ import annotations

from importlib import resources

__all__ = ["default_network_path", "provenance_path", "NETWORK_FILE", "PROVENANCE_FILE"]

NETWORK_FILE = "taxinet_default.onnx"
PROVENANCE_FILE = "provenance.json"


def default_network_path() -> str:
    """Filesystem path of the shipped default network (package data)."""
    return str(resources.files(__name__) / NETWORK_FILE)


def provenance_path() -> str:
    """Filesystem path of the shipped provenance sidecar (package data)."""
    return str(resources.files(__name__) / PROVENANCE_FILE)
