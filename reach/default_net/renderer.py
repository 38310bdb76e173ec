"""A small procedural renderer: the taxiway seen from a wing camera, 8 × 16 grey pixels.

This is the "world" the default TaxiNet-like network is trained on: the image a
camera on the right wing sees at crosstrack error ``p`` [m] and heading error ``theta_deg`` [deg],
under two nuisance factors, the latents of the network's contract:

* ``z1`` = lighting: overall brightness, contrast and a left/right sun shading gradient;
* ``z2`` = line wear: how faded and how blurred the painted lines are.

Geometry (pinhole camera, flat ground). The camera sits ``CAMERA_RIGHT_M`` to the right of the
aircraft's axis at height ``CAMERA_HEIGHT_M``; its rows look down at fixed angles below the horizon
(row r sees the ground at forward distance d_r) and its columns are evenly spaced in tan(bearing).
A ground point at forward distance x and lateral offset y (aircraft frame, y to the right) lies at
world crosstrack Y = p + x·sin θ + y·cos θ (θ positive = nose turned right, p positive = right of
the centreline). The taxiway has a yellow centreline at Y = 0 and white edge lines at
Y = ±HALF_WIDTH_M, drawn as soft (Gaussian) stripes on asphalt, and each pixel is the mean of
``SUPERSAMPLE``² sub-samples, so the image is a smooth function of (p, θ, z): that keeps the
trained generator, and hence the exported network, smooth in the states (small linearization
residuals in the analysis).

Everything is vectorised over a batch: ``render(p, theta_deg, z1, z2)`` with arrays of shape (N,)
returns (N, 8, 16) floats in about [0, 1]. Deterministic: no randomness inside.
"""
from __future__ import annotations

import numpy as np

__all__ = ["render", "ROWS", "COLS", "CAMERA_RIGHT_M", "CAMERA_HEIGHT_M", "HALF_WIDTH_M",
           "SUPERSAMPLE"]

ROWS = 8
COLS = 16
SUPERSAMPLE = 3
CAMERA_RIGHT_M = 5.0        # wing camera: 5 m right of the aircraft's axis
CAMERA_HEIGHT_M = 3.0
HALF_WIDTH_M = 11.5         # taxiway half width (edge lines)
_DEPRESSION_DEG = (3.5, 22.0)   # rows: angle below the horizon, top row to bottom row
_TAN_HALF_FOV = 1.25            # columns: tan(bearing) in [-1.25, 1.25] (about ±51°)
_CENTRE_W_M = 0.45          # half widths of the painted stripes [m]
_EDGE_W_M = 0.35


def _rays() -> tuple[np.ndarray, np.ndarray]:
    """Forward distance x and lateral offset y (aircraft frame, camera-relative) per sub-pixel."""
    s = SUPERSAMPLE
    r = (np.arange(ROWS * s) + 0.5) / (ROWS * s)
    c = (np.arange(COLS * s) + 0.5) / (COLS * s)
    dep = np.deg2rad(_DEPRESSION_DEG[0] + r * (_DEPRESSION_DEG[1] - _DEPRESSION_DEG[0]))
    x = CAMERA_HEIGHT_M / np.tan(dep)                      # (R,) forward distance [m]
    tan_b = (2.0 * c - 1.0) * _TAN_HALF_FOV                # (C,)
    xx = np.repeat(x[:, None], COLS * s, axis=1)
    yy = x[:, None] * tan_b[None, :]
    return xx, yy


_X, _Y = _rays()


def render(p: np.ndarray, theta_deg: np.ndarray, z1: np.ndarray, z2: np.ndarray) -> np.ndarray:
    """Images (N, 8, 16) for crosstrack p [m], heading θ [deg], lighting z1, line wear z2."""
    p, th, z1, z2 = (np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in
                     (p, theta_deg, z1, z2))
    p, th, z1, z2 = np.broadcast_arrays(p, th, z1, z2)
    n = p.shape[0]
    t = np.deg2rad(th)[:, None, None]
    sin_t, cos_t = np.sin(t), np.cos(t)
    xc = _X[None] + 0.0
    yc = _Y[None] + CAMERA_RIGHT_M
    # World crosstrack of each ground point seen by each sub-pixel.
    yw = p[:, None, None] + xc * sin_t + yc * cos_t
    # Line wear: fainter and wider (blurred) lines as z2 grows.
    wear = (z2[:, None, None] + 1.0) / 2.0                 # z2 in [-1, 1] -> [0, 1]
    blur = 1.0 + 0.6 * wear
    amp_centre = 0.55 * (1.0 - 0.55 * wear)
    amp_edge = 0.45 * (1.0 - 0.45 * wear)
    # A stripe is drawn at least as wide as a fraction of the sub-pixel footprint (x·Δtan/s) so
    # the far rows do not alias.
    foot = 0.5 * xc * (2.0 * _TAN_HALF_FOV / (COLS * SUPERSAMPLE))
    wc = np.sqrt((_CENTRE_W_M * blur) ** 2 + foot ** 2)
    we = np.sqrt((_EDGE_W_M * blur) ** 2 + foot ** 2)
    lines = (amp_centre * (_CENTRE_W_M * blur / wc) * np.exp(-0.5 * (yw / wc) ** 2)
             + amp_edge * (_EDGE_W_M * blur / we) * np.exp(-0.5 * ((yw - HALF_WIDTH_M) / we) ** 2)
             + amp_edge * (_EDGE_W_M * blur / we) * np.exp(-0.5 * ((yw + HALF_WIDTH_M) / we) ** 2))
    # Grass beyond the edges is darker than asphalt (a soft step), a cue far from the centre.
    grass = 0.12 / (1.0 + np.exp(-(np.abs(yw) - HALF_WIDTH_M - 1.5) / 0.8))
    # Asphalt gets slightly lighter towards the horizon (haze).
    haze = 0.08 * (1.0 - np.arange(ROWS * SUPERSAMPLE) / (ROWS * SUPERSAMPLE))[None, :, None]
    scene = 0.30 + haze - grass + lines
    # Lighting: brightness/contrast and a left-right sun gradient.
    bright = 1.0 + 0.22 * z1[:, None, None]
    col = np.linspace(-1.0, 1.0, COLS * SUPERSAMPLE)[None, None, :]
    shade = 0.06 * z1[:, None, None] * col
    img = scene * bright + shade
    s = SUPERSAMPLE
    img = img.reshape(n, ROWS, s, COLS, s).mean(axis=(2, 4))
    return img
