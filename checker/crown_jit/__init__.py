"""CROWN bounds and the float32 margin for chain networks, compiled per box (numba).

Why this exists: on the branch-and-bound boxes of the TaxiNet networks only a few dozen of the
256 neurons per layer are alive and a handful unstable, so a box's real work is ~10^5
multiply-adds; the numpy engine (:mod:`checker.bounds`, :mod:`checker.crown_chain`) spends
~1 ms per box in array overhead (padding boxes into groups, gathers, dense IBP). This package does
the *same* computation box by box in compiled loops restricted to the live neurons: measured on
AllInOne.onnx cell boxes, 0.25 against 0.65 ms per box at latent width 0.025 and 2.3 against
7 ms on the whole latent box (the whole-process ratio is in ``make bench``, section
``baseline``). Each layer is a few passes over its neurons (IBP from the live inputs, the known
bounds, the outward float32 store, the relaxation of the live neurons) in buffers allocated
once per call, every loop over a weight matrix reads it once (|W| taken on the fly), and the
backward passes' products call BLAS directly (:mod:`.workspace`, :mod:`.blas`; BENCHMARKS.md,
"control bounds: the kernel" and "the per-box pass in buffers").

What is computed, per box (identical to ``crown_pre(net, lo, hi)`` followed by
``linear_lower`` and :func:`checker.float_margin.float32_error`, up to float64 summation order,
tested to 1e-9 relative in ``tests/checker/test_crown_jit.py``):

* pre-activation bounds of every ReLU layer: IBP (centre/radius), then for a layer that does not
  read the input, CROWN rows (+e_i and -e_i) for each neuron IBP leaves unstable, back through
  every lower layer with the CROWN relaxation of that layer (chord above; lower slope 1 if
  u >= -l else 0), intersected with IBP;
* lower bounds of the rows ``a_x x + a_y N(x) + c_row`` by one more backward pass from the output;
* optionally (``alpha_steps``) alpha-CROWN on that output pass: the lower slopes of the
  unstable ReLUs as free parameters in [0, 1], raised by projected Adam steps with every
  pre-activation bound fixed (:mod:`.alpha` holds its soundness argument);
* the forward-error bound of float32 inference for the rows ``a_y`` (Higham Thm 3.5 with the
  live-term count, interval Jacobian back from the output): the same formula and thresholds as
  :func:`checker.float_margin.float32_error`, whose docstring holds the soundness argument.

Soundness is the numpy engine's: every step is a valid linear relaxation in float64 on the
exact float64 values of the float32 weights; the float64 rounding of these loops (relative ~1e-16
of the magnitudes involved) is covered by the float32 margin, which the caller multiplies by
``VerifyOptions.float_safety`` (4). Dead neurons (u <= 0) have zero slopes and pass nothing back,
so restricting every product to live neurons drops only exact zeros (their slopes are not
even stored).

Chain networks only (node k reads node k-1, Affine and Relu alternating, the last node Affine);
:func:`available` says whether a network can take this path.

The modules, one concern each (the compiled ones in nopython numba, cached on disk with a key
that covers every file here, :mod:`.jit`):

    kernel          the entry points: available, ChainKernel, bound_rows, bound_rows_known
    box             the per-box pass, composed of the parts below, and the loop over boxes
    workspace       the buffers of a call, allocated once and reused by every box
    forward         the layer sweep: IBP, known bounds, CROWN rows of unstable neurons, the
                    float32 store, the relaxation of the live neurons
    backward        CROWN's backward pass, and the output rows with both lower slopes
    alpha           alpha-CROWN on the output pass
    float32_error   the forward-error bound of float32 inference
    blas            the backward products as one direct dgemm call
    jit             numba, and the cache key over the package's files
"""
from __future__ import annotations

from checker.crown_jit.alpha import ALPHA_LR
from checker.crown_jit.kernel import ChainKernel, available, bound_rows, bound_rows_known

__all__ = ["available", "ChainKernel", "bound_rows", "bound_rows_known", "ALPHA_LR"]
