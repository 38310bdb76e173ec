"""The compiled chain CROWN (checker.crown_jit) equals the numpy engine and encloses samples."""
from pathlib import Path

import numpy as np
import pytest

from checker import crown_jit
from checker.crown_jit import box as jit_box, jit
from checker.crown_jit.blas import _dgemm_address, _gemm
from checker.crown_jit.float32_error import _mirror_rows
from checker.bounds import crown_pre, linear_lower
from checker.float_margin import float32_error
from checker.io.onnx_graph import load_network

from tests.checker.nets import random_case


def _subboxes(box, rng, n):
    """n random sub-boxes of box (n_in, 2), from thin to the whole box."""
    w = (box[:, 1] - box[:, 0]) * rng.uniform(0.02, 1.0, (n, 1)) ** 2
    lo = box[:, 0] + rng.random((n, len(box))) * (box[:, 1] - box[:, 0] - w)
    return lo, lo + w


def _numpy_rows(net, lo, hi, a_x, a_y):
    bnd = crown_pre(net, lo, hi)
    lb, _ = linear_lower(net, bnd, a_x, a_y, np.zeros(a_y.shape[0]))
    return lb, float32_error(net, bnd, a_y)


def _assert_same(net, lo, hi, a_x, a_y):
    lb, err = _numpy_rows(net, lo, hi, a_x, a_y)
    lb_j, err_j = crown_jit.bound_rows(crown_jit.ChainKernel(net), lo, hi, a_y, a_x)
    scale = 1.0 + np.abs(lb)
    assert np.max(np.abs(lb_j - lb) / scale) < 1e-9
    assert np.max(np.abs(err_j - err) / (1e-300 + np.abs(err))) < 1e-9
    return lb_j, err_j


@pytest.mark.parametrize("seed", range(6))
def test_equals_numpy_engine_and_encloses_samples(tmp_path, seed):
    net, spec = random_case(tmp_path, 700 + seed, n_in=3, widths=(12, 10, 8), n_out=2,
                            skip=False)
    assert crown_jit.available(net)
    rng = np.random.default_rng(seed)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 60)
    a_y, a_x = rng.normal(size=(3, 2)), rng.normal(size=(3, 3))
    lb, err = _assert_same(net, lo, hi, a_x, a_y)
    assert np.all(err > 0)
    # soundness: no sampled point of a box goes below its row bound
    x = lo[:, None, :] + rng.random((lo.shape[0], 200, 3)) * (hi - lo)[:, None, :]
    vals = x @ a_x.T + net.evaluate(x.reshape(-1, 3)).reshape(x.shape[0], 200, 2) @ a_y.T
    assert np.all(vals.min(axis=1) >= lb - 1e-9)


def test_mirrored_rows_share_the_error_and_still_equal_the_numpy_engine(tmp_path):
    # the kernel gives a row that is the exact negation (or a copy) of an earlier one that
    # row's float32 error; the numpy engine computes every row on its own
    net, spec = random_case(tmp_path, 731, n_in=3, widths=(12, 10, 8), n_out=2, skip=False)
    rng = np.random.default_rng(31)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 40)
    r0, r1 = rng.normal(size=2), rng.normal(size=2)
    a_y = np.stack([r0, -r0, r1, r0, -r1, 0.5 * r0])
    lb, err = _assert_same(net, lo, hi, rng.normal(size=(6, 3)), a_y)
    assert np.array_equal(err[:, 1], err[:, 0]) and np.array_equal(err[:, 4], err[:, 2])
    assert not np.allclose(err[:, 5], err[:, 0])       # a scaled row is not a mirror
    assert _mirror_rows(a_y).tolist() == [0, 0, 2, 0, 2, 5]


def test_dead_layer_and_point_boxes(tmp_path):
    """Boxes where a whole layer is dead (nothing passes back) and zero-width boxes."""
    net, spec = random_case(tmp_path, 77, n_in=2, widths=(6, 6), n_out=1, skip=False)
    last_relu_affine = [n for n in net.nodes if hasattr(n, "bias")][-2]
    last_relu_affine.bias[:] = -1e6                      # every neuron of the last ReLU dead
    box = np.asarray(spec.queries[0].input_box)
    rng = np.random.default_rng(1)
    lo, hi = _subboxes(box, rng, 10)
    lo = np.vstack([lo, box[:, 0][None]])
    hi = np.vstack([hi, box[:, 0][None]])                 # a point box
    lb, _ = _assert_same(net, lo, hi, np.zeros((2, 2)), np.array([[1.0], [-1.0]]))
    out_bias = net.nodes[-1].bias[0]
    assert np.allclose(lb[:, 0], out_bias) and np.allclose(lb[:, 1], -out_bias)


def test_neurons_fixed_at_zero_count_as_live(tmp_path):
    """A neuron whose pre-activation is exactly 0 on the box (l = u = 0) has slope 1 and is
    live in CROWN's relaxation; the kernel's live list must hold it (it sizes that list)."""
    net, spec = random_case(tmp_path, 79, n_in=3, widths=(10, 8, 6), n_out=1, skip=False)
    affines = [n for n in net.nodes if hasattr(n, "bias")]
    for a, rows in zip(affines[:3], ([0, 3, 7], [1, 2], [0, 5])):
        a.weights[0][rows] = 0.0
        a.bias[rows] = 0.0
    box = np.asarray(spec.queries[0].input_box)
    lo, hi = _subboxes(box, np.random.default_rng(5), 40)
    _assert_same(net, lo, hi, np.zeros((2, 3)), np.array([[1.0], [-1.0]]))
    kernel = crown_jit.ChainKernel(net)
    _, _, pre_l, pre_u, _ = crown_jit.bound_rows_known(
        kernel, lo, hi, np.array([[1.0]]), *_root_known(kernel, lo.shape[0]),
        np.ones(lo.shape[0], bool))
    assert np.all(pre_l[:, [0, 3, 7]] <= 0) and np.all(pre_u[:, [0, 3, 7]] >= 0)


def test_skip_connections_are_not_available(tmp_path):
    net, _ = random_case(tmp_path, 5, n_in=2, widths=(6, 6), skip=True)
    assert not crown_jit.available(net)
    with pytest.raises(ValueError):
        crown_jit.ChainKernel(net)


def test_bad_shapes_are_refused(tmp_path):
    net, _ = random_case(tmp_path, 6, n_in=2, widths=(6,), n_out=2, skip=False)
    k = crown_jit.ChainKernel(net)
    with pytest.raises(ValueError):
        crown_jit.bound_rows(k, np.zeros((3, 3)), np.ones((3, 3)), np.ones((1, 2)))
    with pytest.raises(ValueError):
        crown_jit.bound_rows(k, np.zeros((3, 2)), np.ones((3, 2)), np.ones((1, 3)))


@pytest.mark.shared
def test_equals_numpy_engine_on_the_paper_network(paper_onnx):
    """Cell-sized boxes of AllInOne.onnx with latent widths from the whole box to 1/64."""
    net = load_network(str(paper_onnx))
    rng = np.random.default_rng(3)
    cell = np.array([20 / 128 / 6.36615, 60 / 128 / 17.247995])
    lo_all, hi_all = [], []
    for wz in (1.6, 0.4, 0.1, 0.025):
        centre = np.c_[rng.uniform(-0.8 + wz / 2, 0.8 - wz / 2, (40, 2)),
                       rng.uniform(-1.4, 1.4, 40), rng.uniform(-1.5, 1.5, 40)]
        half = 0.5 * np.r_[wz, wz, cell]
        lo_all.append(centre - half)
        hi_all.append(centre + half)
    lo, hi = np.vstack(lo_all), np.vstack(hi_all)
    _assert_same(net, lo, hi, np.zeros((2, 4)), np.array([[1.0], [-1.0]]))


def _pre_activations(kernel, x):
    """Every ReLU layer's input at the points x (N, n_in), side by side (N, n_relu)."""
    out, v = [], x
    for w, b in zip(list(kernel.weights)[:-1], list(kernel.biases)[:-1]):
        z = v @ w.T + b
        out.append(z)
        v = np.maximum(z, 0.0)
    return np.hstack(out)


def _root_known(kernel, n):
    return (np.full((n, kernel.n_relu), -np.inf, np.float32),
            np.full((n, kernel.n_relu), np.inf, np.float32))


@pytest.mark.parametrize("seed", range(3))
def test_known_bounds_flow_to_the_halves_and_stay_valid(tmp_path, seed):
    """A parent's pre-activation bounds given to its halves: the halves' bounds lie inside
    them, still hold every sampled pre-activation and output, and without them the same
    halves get the numpy engine's bound (so the only change is the intersection)."""
    net, spec = random_case(tmp_path, 900 + seed, n_in=3, widths=(12, 10, 8), n_out=1,
                            skip=False)
    k = crown_jit.ChainKernel(net)
    rng = np.random.default_rng(seed)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 30)
    a_y = np.array([[-1.0]])
    kl, ku = _root_known(k, lo.shape[0])
    lb_p, _, pl, pu, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, np.ones(30, bool))
    assert pl.dtype == np.float32 and pl.shape == (30, k.n_relu)
    # the float32 store is outward of the float64 bounds the numpy engine computes
    bnd = crown_pre(net, lo, hi)
    ref_l = np.hstack([bnd.pre[j][0] for j in sorted(bnd.pre)])
    ref_u = np.hstack([bnd.pre[j][1] for j in sorted(bnd.pre)])
    assert np.all(pl <= ref_l) and np.all(pu >= ref_u)
    assert np.allclose(pl, ref_l, rtol=1e-6, atol=1e-9)
    mid = 0.5 * (lo + hi)
    c_lo, c_hi = np.vstack([lo, np.where(np.arange(3) == 0, mid, lo)]), \
        np.vstack([np.where(np.arange(3) == 0, mid, hi), hi])
    kl2, ku2 = np.vstack([pl, pl]), np.vstack([pu, pu])
    lb_c, err_c, cl, cu, lin_c = crown_jit.bound_rows_known(k, c_lo, c_hi, a_y, kl2, ku2,
                                                     np.ones(60, bool))
    assert np.all(cl >= kl2) and np.all(cu <= ku2) and np.all(err_c > 0)
    x = c_lo[:, None, :] + rng.random((60, 300, 3)) * (c_hi - c_lo)[:, None, :]
    pre = _pre_activations(k, x.reshape(-1, 3)).reshape(60, 300, -1)
    assert np.all(pre >= cl[:, None, :]) and np.all(pre <= cu[:, None, :])
    y = net.evaluate(x.reshape(-1, 3)).reshape(60, 300)
    assert np.all(-y.max(axis=1) >= lb_c[:, 0] - 1e-9)
    # the linear bound: below -y at every sample, its box minimum is the lower bound
    line = np.einsum("bpn,bn->bp", x, lin_c[:, 0, :3]) + lin_c[:, 0, 3:]
    assert np.all(-y >= line - 1e-9)
    a, c = lin_c[:, 0, :3], lin_c[:, 0, 3]
    np.testing.assert_allclose(c + np.minimum(a * c_lo, a * c_hi).sum(axis=1), lb_c[:, 0],
                               rtol=1e-9, atol=1e-9)
    # no known bounds and one slope choice: exactly the plain path; two slopes: never worse
    kl0, ku0 = _root_known(k, 60)
    lb0, _, _, _, _ = crown_jit.bound_rows_known(k, c_lo, c_hi, a_y, kl0, ku0, np.ones(60, bool),
                                                 two_slopes=False)
    lb_ref, _ = crown_jit.bound_rows(k, c_lo, c_hi, a_y)
    np.testing.assert_array_equal(lb0, lb_ref)
    lb2, _, _, _, _ = crown_jit.bound_rows_known(k, c_lo, c_hi, a_y, kl0, ku0, np.ones(60, bool))
    assert np.all(lb2 >= lb0) and np.all(-y.max(axis=1) >= lb2[:, 0] - 1e-9)


def test_zero_slopes_help_on_some_boxes_and_stay_below_the_network(tmp_path):
    """The second relaxation (lower slope 0 at unstable ReLUs) is live and valid: on random
    boxes it wins somewhere, and the better bound is still below every sampled value."""
    net, spec = random_case(tmp_path, 950, n_in=3, widths=(16, 16, 12), n_out=1, skip=False)
    k = crown_jit.ChainKernel(net)
    rng = np.random.default_rng(2)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 200)
    kl, ku = _root_known(k, 200)
    for sign in (1.0, -1.0):
        a_y = np.array([[sign]])
        one, _, _, _, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, np.ones(200, bool),
                                                     two_slopes=False)
        two, _, _, _, lin = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku,
                                                       np.ones(200, bool))
        assert np.all(two >= one) and np.any(two > one + 1e-9)
        x = lo[:, None, :] + rng.random((200, 200, 3)) * (hi - lo)[:, None, :]
        y = sign * net.evaluate(x.reshape(-1, 3)).reshape(200, 200)
        assert np.all(y.min(axis=1) >= two[:, 0] - 1e-9)
        line = np.einsum("bpn,bn->bp", x, lin[:, 0, :3]) + lin[:, 0, 3:]
        assert np.all(y >= line - 1e-9)


def test_known_bounds_are_used_and_the_error_can_be_skipped(tmp_path):
    """Forged known bounds (the middle half of each neuron's true range: not valid, so only
    for this test) change the bound: they are read. need_err False returns a zero error and
    the same lower bound."""
    net, spec = random_case(tmp_path, 931, n_in=3, widths=(12, 10), n_out=1, skip=False)
    k = crown_jit.ChainKernel(net)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), np.random.default_rng(0), 8)
    a_y = np.array([[1.0]])
    kl, ku = _root_known(k, 8)
    lb, err, pl, pu, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, np.ones(8, bool))
    lb_s, err_s, _, _, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, np.zeros(8, bool))
    np.testing.assert_array_equal(lb, lb_s)
    assert np.all(err > 0) and np.all(err_s == 0)
    w = pu - pl
    lb_f, _, _, _, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, pl + 0.25 * w, pu - 0.25 * w,
                                               np.ones(8, bool))
    assert np.any(np.abs(lb_f - lb) > 1e-6)
    with pytest.raises(ValueError, match="known bounds"):
        crown_jit.bound_rows_known(k, lo, hi, a_y, pl[:2], pu, np.ones(8, bool))


def test_alpha_steps_raise_the_bound_and_stay_below_the_network(tmp_path):
    """alpha-CROWN on the output pass (checker.crown_jit.alpha): never below the two-slope bound,
    above it on some boxes, and bound and line still below every sampled value; re-bounding
    with the box's own pre-activation bounds and no CROWN rows gives the same bound."""
    net, spec = random_case(tmp_path, 951, n_in=3, widths=(16, 16, 12), n_out=1, skip=False)
    k = crown_jit.ChainKernel(net)
    rng = np.random.default_rng(3)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 200)
    kl, ku = _root_known(k, 200)
    a_y = np.array([[-1.0], [1.0]])
    need = np.ones(200, bool)
    two, _, pl, pu, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, need)
    alpha, _, _, _, lin = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, need,
                                                     alpha_steps=20, alpha_lr=0.2)
    assert np.all(alpha >= two) and np.any(alpha > two + 1e-6)
    x = lo[:, None, :] + rng.random((200, 400, 3)) * (hi - lo)[:, None, :]
    x[:, :8] = lo[:, None, :] + (hi - lo)[:, None, :] * rng.integers(0, 2, (200, 8, 3))
    y = net.evaluate(x.reshape(-1, 3)).reshape(200, 400)
    for q, rows in enumerate((-y, y)):
        assert np.all(rows.min(axis=1) >= alpha[:, q] - 1e-9)
        line = np.einsum("bpn,bn->bp", x, lin[:, q, :3]) + lin[:, q, 3:]
        assert np.all(rows >= line - 1e-9)
    again, _, _, _, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, pl, pu, ~need,
                                                   alpha_steps=20, alpha_lr=0.2,
                                                   crown_rows=False)
    np.testing.assert_allclose(again, alpha, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="alpha_steps"):
        crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, need, alpha_steps=-1)


@pytest.mark.parametrize("out_w, x_min", [(-2.0, 1.0), (2.0, -1.0)])
def test_alpha_never_leaves_zero_one_where_that_would_beat_the_minimum(tmp_path, out_w, x_min):
    """y = relu(x) + out_w (x + 5) on [-1, 1]: a CROWN slope (1 or 0) is exact, and the gradient
    pushes the free slope out of [0, 1] (above 1 for out_w = -2, below 0 for +2), where the
    'bound' would pass the true minimum at x_min. The alpha bound must stay at or below it."""
    from tests.checker.nets import save_relu_net

    path = save_relu_net(tmp_path / "one.onnx", np.random.default_rng(0), 1, [2], 1,
                         batch=False)
    net = load_network(str(path))
    first, last = [n for n in net.nodes if hasattr(n, "bias")]
    first.weights[0][:] = [[1.0], [1.0]]          # h = (relu(x + 5), relu(x)): x + 5 stable
    first.bias[:] = [5.0, 0.0]
    last.weights[0][:] = [[out_w, 1.0]]
    last.bias[:] = [0.0]
    k = crown_jit.ChainKernel(net)
    lo, hi = np.array([[-1.0]]), np.array([[1.0]])
    kl, ku = _root_known(k, 1)
    true_min = float(net.evaluate(np.array([[x_min]]))[0, 0])
    lb, _, _, _, _ = crown_jit.bound_rows_known(k, lo, hi, np.array([[1.0]]), kl, ku,
                                                np.ones(1, bool), alpha_steps=30,
                                                alpha_lr=0.3)
    assert lb[0, 0] <= true_min + 1e-9
    assert lb[0, 0] >= true_min - 1e-6        # and CROWN's best slope (1, or 0) is exact here


def test_row_indexed_known_and_out_give_the_copied_form_and_refuse_a_row_read(tmp_path):
    # block_bab keeps one row of known bounds per open box and lets each half read its
    # parent's row and write a fresh one: the same numbers as passing copies
    net, spec = random_case(tmp_path, 951, n_in=3, widths=(12, 10, 8), n_out=1, skip=False)
    k = crown_jit.ChainKernel(net)
    rng = np.random.default_rng(51)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 12)
    a_y = np.array([[-1.0], [1.0]])
    kl, ku = _root_known(k, 12)
    _, _, pl, pu, _ = crown_jit.bound_rows_known(k, lo, hi, a_y, kl, ku, np.ones(12, bool))
    mid = 0.5 * (lo + hi)
    c_lo = np.vstack([lo, np.where(np.arange(3) == 1, mid, lo)])
    c_hi = np.vstack([np.where(np.arange(3) == 1, mid, hi), hi])
    parent = np.tile(np.arange(12), 2)
    need = rng.random(24) < 0.5
    copied = crown_jit.bound_rows_known(k, c_lo, c_hi, a_y, pl[parent], pu[parent], need)
    store_l = np.vstack([pl, np.zeros((30, k.n_relu), np.float32)])
    store_u = np.vstack([pu, np.zeros((30, k.n_relu), np.float32)])
    fresh = 12 + rng.permutation(30)[:24]
    rows = crown_jit.bound_rows_known(k, c_lo, c_hi, a_y, store_l, store_u, need,
                                      known_rows=parent, out=(store_l, store_u, fresh))
    for a, b in zip(copied[:2] + copied[4:], rows[:2] + rows[4:]):
        assert np.array_equal(a, b)
    assert rows[2] is store_l and np.array_equal(store_l[fresh], copied[2])
    assert np.array_equal(store_u[fresh], copied[3]) and np.array_equal(store_l[:12], pl)
    with pytest.raises(ValueError, match="may not write a row"):
        crown_jit.bound_rows_known(k, c_lo, c_hi, a_y, store_l, store_u, need,
                                   known_rows=parent, out=(store_l, store_u, parent))
    with pytest.raises(ValueError, match="known_rows"):
        crown_jit.bound_rows_known(k, c_lo, c_hi, a_y, store_l, store_u, need,
                                   known_rows=parent + 100)


def test_the_direct_dgemm_call_gives_np_dots_numbers_bit_for_bit():
    """crown_jit.blas._gemm calls scipy's dgemm on raw addresses (no array views); it must give
    exactly what np.dot gives (the call numba makes), or the kernel's bounds would move."""
    if jit._nb is None:
        pytest.skip("numba not installed")
    blas = (_dgemm_address(), np.zeros(6, dtype=np.int32), np.array([1.0, 0.0]),
            np.array([ord("n")], dtype=np.uint8))
    rng = np.random.default_rng(3)
    for m, k, n in [(2, 1, 2), (2, 3, 2), (7, 1, 300), (300, 17, 4), (64, 256, 13)] + [
            tuple(int(v) for v in rng.integers(2, 90, 3)) for _ in range(60)]:
        x, y = rng.standard_normal((m, k)), rng.standard_normal((k, n))
        y[rng.random((k, n)) < 0.2] = 0.0
        out = np.full((m, n), np.nan)
        _gemm(x.ctypes.data, y.ctypes.data, out.ctypes.data, m, k, n, blas)
        assert np.array_equal(out, np.dot(x, y)), (m, k, n)


def test_every_kernels_cache_key_covers_every_file_of_the_package(tmp_path):
    """numba keys a cached function on its own file, and _one_box calls the kernels of the
    other files: each kernel's key also holds the digest of every file of the package
    (jit.PackageCache), so a change to any of them recompiles, never reuses stale code."""
    if jit._nb is None:
        pytest.skip("numba not installed")
    folder = Path(jit.__file__).parent
    assert jit.SOURCES == jit.sources_digest(folder)
    for changed in sorted(folder.glob("*.py")):              # one byte more in any file
        copy = tmp_path / changed.stem
        copy.mkdir()
        for f in folder.glob("*.py"):
            (copy / f.name).write_bytes(f.read_bytes() + (b"#" if f == changed else b""))
        assert jit.sources_digest(copy) != jit.SOURCES, changed.name
    import importlib
    from numba.core.dispatcher import Dispatcher

    kernels = {obj for f in folder.glob("*.py") if f.stem != "__init__"
               for obj in vars(importlib.import_module(f"checker.crown_jit.{f.stem}")).values()
               if isinstance(obj, Dispatcher)}
    assert {jit_box._one_box, jit_box._boxes} <= kernels and len(kernels) >= 10
    for kernel in kernels:
        assert isinstance(kernel._cache, jit.PackageCache), kernel
        key = kernel._cache._index_key((), kernel.targetctx.codegen())
        assert key[-1] == jit.SOURCES
