"""Exact minimum of a property margin for one-hidden-layer nets, by activation enumeration."""
from __future__ import annotations

import itertools

import numpy as np
from scipy.optimize import linprog

from checker.io.onnx_graph import Affine, Network, Relu
from checker.spec import Query


def exact_disjunct_min(net: Network, query: Query, k: int) -> float:
    """min over the box of max_r (A_x x + A_y N(x) - b)_r for disjunct k (LP per pattern)."""
    first, relu, out = net.nodes[1], net.nodes[2], net.nodes[3]
    assert isinstance(first, Affine) and isinstance(relu, Relu) and isinstance(out, Affine)
    w0, b0 = first.weights[0], first.bias
    wy = {p: w for p, w in zip(out.parents, out.weights)}
    d = query.disjuncts[k]
    n, h = net.n_inputs, relu.size
    best = np.inf
    for pattern in itertools.product((0.0, 1.0), repeat=h):
        s = np.array(pattern)
        # y = wy[2] diag(s) (w0 x + b0) + wy[0] x + out.bias
        my = wy.get(2, np.zeros((out.size, h))) * s
        y_x = my @ w0 + wy.get(0, np.zeros((out.size, n)))
        y_c = my @ b0 + out.bias
        rows_x = d.a_x + d.a_y @ y_x                       # (m, n)
        rows_c = d.a_y @ y_c - d.b
        # variables (x, t): min t, rows_x x + rows_c <= t, pattern signs
        a_ub = [np.append(rows_x[r], -1.0) for r in range(len(d.b))]
        b_ub = [-rows_c[r] for r in range(len(d.b))]
        for i in range(h):
            sign = -1.0 if s[i] else 1.0           # active: w0 x + b0 >= 0
            a_ub.append(np.append(sign * w0[i], 0.0))
            b_ub.append(-sign * b0[i])
        bounds = [tuple(q) for q in query.input_box] + [(None, None)]
        res = linprog(np.eye(1, n + 1, n).ravel(), A_ub=np.array(a_ub), b_ub=np.array(b_ub),
                      bounds=bounds, method="highs")
        if res.status == 0:
            best = min(best, float(res.fun))
    return best
