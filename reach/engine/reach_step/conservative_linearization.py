"""The stepping loop of ``reach_step``: conservative linearization, one 0.01 s step at a time.

Method and soundness argument: see ``reach.engine.reach_step.reachability`` (Althoff, Stursberg, Buss,
CDC 2008; CORA ``linReach``). This module is the hot loop, with the Taylor enclosure of each
step's linear part (:func:`taylor_enclosure`): n-vectors and n×n matrices are Python floats
(numpy's per-call cost would dominate for n = 2), the generator matrix is numpy.

Rounding: every float result that enters a set gets 1e-12 (``_REL``) times the magnitudes that
produced it added to a box term. Each quantity here comes from at most a few hundred flops of
relative error 2^-53 each, and sums of at most 4000 generators (checked by the caller), so the
accumulated rounding error is below 1e-12 of those magnitudes; ``_TINY`` covers underflow.

Control channels: the model has m channels φ_l = a_l·x + b_l + u_l (the network's outputs, then
the plant's disturbances with a = 0, b = 0); every per-channel quantity is a list over l, and a
sum over channels starts from its first term (``_csum``), so one channel does exactly the
arithmetic of a scalar control.

Glossary: c, g = center and generators of the current set R₀; x*, φ* = linearization point
(``xs``, ``phis``, m values); y = x - x*; s_lo/s_hi = box of the time-interval set in y; err = assumed
abstraction-error box [L̄]; fin = box terms of the end set; ti = box terms of the time-interval set.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from reach.base.verdicts import ReachStatus
from reach.engine.reach_step.abstraction_error import lagrange_remainder
from reach.engine.reach_step.taylor_coefficients import TaylorCoefficients
from reach.sets.rounding import REL as _REL, TINY as _TINY, U2 as _U2
from reach.sets.zonotope import Zonotope, girard_reduce
from reach.systems.plant import DifferentiablePlant
from reach.systems.linear_controller import LinearControllerModel

if TYPE_CHECKING:
    from reach.base.reach_options import ReachOptions

__all__ = ["LinearizationRun", "TaylorEnclosure", "taylor_enclosure"]

_INFL = 1.0 + 1e-10


def _mv(m: list[list[float]], v: list[float]) -> list[float]:
    """Matrix-vector product of nested lists."""
    return [sum([x * y for x, y in zip(row, v)]) for row in m]


def _dot(u: list[float], v: list[float]) -> float:
    """Dot product of lists."""
    return sum([x * y for x, y in zip(u, v)])


def _csum(terms: list[float]) -> float:
    """Σ over the control channels, from the first term (one channel: that term itself)."""
    t = terms[0]
    for v in terms[1:]:
        t += v
    return t


# -- the linear part: Taylor enclosures of one step (bounds and soundness in
# ``reach.engine.reach_step.taylor_coefficients``), evaluated in Python floats --

@dataclass(frozen=True, eq=False)
class TaylorEnclosure:
    """The matrices of one linear step: ``exp`` (numpy) maps the generators; the rest are nested
    lists of floats (n×n); ``*_rad``, ``corr_*`` and ``input_higher`` are entrywise ≥ 0."""

    exp: np.ndarray
    exp_list: list[list[float]]
    exp_abs: list[list[float]]
    exp_rad: list[list[float]]
    integral: list[list[float]]
    integral_abs: list[list[float]]
    integral_rad: list[list[float]]
    corr_state: list[list[float]]
    corr_input: list[list[float]]
    input_higher: list[list[float]]


def _poly(c: tuple[float, ...], x: float) -> float:
    """Σ c_k x^k (Horner)."""
    s = 0.0
    for ck in reversed(c):
        s = s * x + ck
    return s


def taylor_enclosure(a_mat: np.ndarray | list[list[float]], coef: TaylorCoefficients
                     ) -> TaylorEnclosure | None:
    """Enclosures for ẏ = A y + c + w over one step; None if ‖A‖r is too large for the tail bound."""
    a = a_mat.tolist() if isinstance(a_mat, np.ndarray) else a_mat
    n = len(a)
    rn = range(n)
    r, terms = coef.r, coef.terms
    abs_a = [[abs(v) for v in row] for row in a]
    nu = max(sum(row) for row in abs_a) * (1.0 + 1e-12)
    an = nu * r
    if not math.isfinite(an) or an > 0.5 * (terms + 2):
        return None
    tail = an ** (terms + 1) / math.factorial(terms + 1) / (1.0 - an / (terms + 2))
    tail = tail * _INFL + 1e-300
    # Σ cᵢ Aⁱ for both signed series, powers by repeated products
    ce, ci = coef.exp, coef.integral
    exp = [[ce[0] if i == j else 0.0 for j in rn] for i in rn]
    integ = [[ci[0] if i == j else 0.0 for j in rn] for i in rn]
    p = a
    for k in range(1, terms + 1):
        if k > 1:
            p = [[sum([p[i][m] * a[m][j] for m in rn]) for j in rn] for i in rn]
        e_k, i_k = ce[k], ci[k]
        for i in rn:
            ei, ii, pi = exp[i], integ[i], p[i]
            for j in rn:
                ei[j] += e_k * pi[j]
                ii[j] += i_k * pi[j]
    e_nu = math.exp(an) * (1.0 + 1e-12)
    rad_e = tail + _REL * e_nu
    rad_i = r * tail + _REL * r * e_nu
    rt = r * tail
    cs = (_poly(coef.corr_state_nu, nu) + tail) * _INFL + 1e-300
    cin = (_poly(coef.corr_input_nu, nu) + rt) * _INFL + 1e-300
    ihi = (_poly(coef.input_higher_nu, nu) + rt) * _INFL + 1e-300
    c1, h1 = coef.corr_input_first * _INFL, coef.input_higher_first * _INFL
    return TaylorEnclosure(
        exp=np.array(exp),
        exp_list=exp,
        exp_abs=[[abs(v) for v in row] for row in exp],
        exp_rad=[[rad_e] * n for _ in rn],
        integral=integ,
        integral_abs=[[abs(v) for v in row] for row in integ],
        integral_rad=[[rad_i] * n for _ in rn],
        corr_state=[[cs] * n for _ in rn],
        corr_input=[[c1 * v + cin for v in row] for row in abs_a],
        input_higher=[[h1 * v + ihi for v in row] for row in abs_a],
    )


class LinearizationRun:
    """State of one ``reach_step`` call; ``run()`` returns (status, steps done, message)."""

    def __init__(self, plant: DifferentiablePlant, model: LinearControllerModel, box0: np.ndarray,
                 k_steps: int, r: float, horizon_s: float, options: ReachOptions,
                 region: np.ndarray | None, init_set: Zonotope | None = None) -> None:
        self.plant, self.opt = plant, options
        self.region = None if region is None else region.tolist()
        self.k_steps, self.r = k_steps, r
        self.time_err = float(Fraction(r) * k_steps - Fraction(horizon_s)) * (1 + 1e-9)
        self.coef = TaylorCoefficients.make(r, options.taylor_terms)
        self.n = n = box0.shape[0]
        self.m = m = model.n_outputs
        self.a = [[float(v) for v in row] for row in model.slopes]
        self.abs_a = [[abs(v) for v in row] for row in self.a]
        self.b = [float(v) for v in model.intercepts]
        self.u_mid, self.u_rad = [], []
        for u_lo, u_hi in model.bounds:
            mid = 0.5 * (u_lo + u_hi)
            self.u_mid.append(mid)
            self.u_rad.append(float(np.nextafter(max(u_hi - mid, mid - u_lo), np.inf)))
        z0 = Zonotope.from_box(box0) if init_set is None else init_set
        self.c, self.g = z0.center.tolist(), z0.generators
        # generator-side rows: I (n), a_l (m), e^{Ar} (n), a_l·e^{Ar} (m)
        self.q = np.zeros((2 * n + 2 * m, n))
        self.q[:n] = np.eye(n)
        self.q[n:n + m] = self.a
        self.boxes = np.empty((k_steps, n, 2))
        self.err_lo = [0.0] * n
        self.err_hi = [0.0] * n
        self.iterations = 0
        self.exit_step: int | None = None
        order_gens = options.zonotope_order * n
        self.max_gens = order_gens
        # reduce in batches (down to 90 % of the limit) so the sort runs every few steps only
        self.reduce_to = max(n, order_gens - max(0, order_gens // 10))

    def run(self) -> tuple[ReachStatus, int, str]:
        """All steps; stop at the first that leaves the region or explodes."""
        lim = 2.0 * self.opt.max_radius
        reg = self.region
        for k in range(self.k_steps):
            msg = self.step(k, last=k == self.k_steps - 1)
            if msg:
                return ReachStatus.EXPLODED, k, f"step {k}: {msg}"
            bk = self.boxes[k].tolist()
            for i, (lo, hi) in enumerate(bk):
                if not (math.isfinite(lo) and math.isfinite(hi) and hi - lo <= lim):
                    return ReachStatus.EXPLODED, k + 1, f"step {k}: set wider than {lim}"
                if reg is not None and (lo < reg[i][0] or hi > reg[i][1]):
                    self.exit_step = k
                    return (ReachStatus.LEFT_REGION, k + 1,
                            f"time-interval set {k} (t in [{k * self.r:.4g}, "
                            f"{(k + 1) * self.r:.4g}] s) leaves the region in state {i}")
        return ReachStatus.OK, self.k_steps, ""

    def step(self, k: int, last: bool) -> str:
        """One step from (c, g); '' on success, else why it failed."""
        plant, a, r, n, m = self.plant, self.a, self.r, self.n, self.m
        rn, rm = range(n), range(m)
        c, g = self.c, self.g
        fc = plant.value_and_jacobian(c, [_dot(a[l], c) + self.b[l] + self.u_mid[l]
                                          for l in rm])[0]
        xs = [c[i] + fc[i] * (0.5 * r) for i in rn]
        if not all(math.isfinite(v) for v in xs):
            xs = list(c)
        phis = [_dot(a[l], xs) + self.b[l] + self.u_mid[l] for l in rm]
        fs, fx, fphi = plant.value_and_jacobian(xs, phis)
        amat = [[fx[i][j] + _csum([fphi[i][l] * a[l][j] for l in rm]) for j in rn] for i in rn]
        if not all(math.isfinite(v) for row in amat for v in row) or not all(
                math.isfinite(v) for v in fs):
            return "linearization point outside the plant's domain"
        te = taylor_enclosure(amat, self.coef)
        if te is None:
            return "‖A‖·r too large for the Taylor remainder bound"
        # generator-side quantities, one matmul: rows I, a_l, e^{Ar}, a_l·e^{Ar}
        q = self.q
        ex = te.exp_list
        q[n + m:] = ex + [[_dot(a[l], [ex[i][j] for i in rn]) for j in rn] for l in rm]
        qg = q @ g
        fac = 1.0 + (g.shape[1] + 2) * _U2
        sums = (np.abs(qg).sum(axis=1) * fac).tolist()
        r0rad, s0 = sums[:n], sums[n:n + m]
        r1rad, s1 = sums[n + m:2 * n + m], sums[2 * n + m:]
        gy1 = qg[n + m:2 * n + m]
        cy = [c[i] - xs[i] for i in rn]
        y0abs = [abs(cy[i]) + r0rad[i] for i in rn]
        hom = _mv(te.exp_rad, y0abs)
        corr_hom = _mv(te.corr_state, y0abs)
        ecy = _mv(te.exp_list, cy)
        ac0 = [_dot(a[l], cy) for l in rm]
        # Δu radius per channel, with the rounding of φ*_l = a_l·x* + b_l + u*_l folded in
        axs = [abs(v) for v in xs]
        u_rad = [self.u_rad[l] + _REL * (_dot(self.abs_a[l], axs) + abs(self.b[l])
                                         + abs(self.u_mid[l]) + abs(phis[l])) + _TINY
                 for l in rm]
        abs_b = [[abs(v) for v in row] for row in fphi]
        bu = [_csum([abs_b[i][l] * u_rad[l] for l in rm]) for i in rn]
        lin_mag = [1.0 + abs(fs[i]) + _csum([(abs_b[i][l] + 1.0) * u_rad[l] for l in rm])
                   for i in rn]
        abs_amat1 = [[abs(v) + 1.0 for v in row] for row in amat]
        err_lo, err_hi = self.err_lo, self.err_hi
        margin = self.opt.error_margin
        # |e^{Ar}|·|y₀|: magnitude of the float products e^{Ar}·c and e^{Ar}·G (rounding margins)
        y0mag = _mv(te.exp_abs, y0abs)
        geo = (te, cy, r0rad, r1rad, s0, s1, ac0, bu, u_rad, hom, corr_hom, ecy, fs, y0mag)
        for _ in range(self.opt.max_error_iterations):
            self.iterations += 1
            s_lo, s_hi, dphi_lo, dphi_hi = self._interval_set(geo, err_lo, err_hi)
            w_lo = [xs[i] + min(s_lo[i], 0.0) - _REL * (abs(xs[i]) + abs(s_lo[i])) - _TINY
                    for i in rn]
            w_hi = [xs[i] + max(s_hi[i], 0.0) + _REL * (abs(xs[i]) + abs(s_hi[i])) + _TINY
                    for i in rn]
            for l in rm:
                w_lo.append(phis[l] + min(dphi_lo[l], 0.0)
                            - _REL * (abs(phis[l]) + abs(dphi_lo[l])) - _TINY)
                w_hi.append(phis[l] + max(dphi_hi[l], 0.0)
                            + _REL * (abs(phis[l]) + abs(dphi_hi[l])) + _TINY)
            hb = plant.hessian_bounds(w_lo, w_hi)
            l_lo, l_hi = lagrange_remainder(hb, n, s_lo + dphi_lo, s_hi + dphi_hi)
            ymax = [max(abs(s_lo[i]), abs(s_hi[i])) for i in rn]
            for i in rn:
                # the linearization's own rounding (f*, A, B): relative _REL of its magnitudes
                sl = _REL * (lin_mag[i] + _dot(abs_amat1[i], ymax)) + _TINY
                l_lo[i] -= sl
                l_hi[i] += sl
            if not all(math.isfinite(v) for v in l_lo + l_hi):
                return "abstraction error unbounded (set outside the plant's domain)"
            if all(err_lo[i] < l_lo[i] and l_hi[i] < err_hi[i] for i in rn):
                break
            err_lo, err_hi = self._guess(l_lo, l_hi, margin)
        else:
            return (f"abstraction-error bound did not converge in "
                    f"{self.opt.max_error_iterations} iterations")
        bk = self.boxes[k]
        for i in rn:
            sl = _REL * abs(xs[i]) + _TINY
            bk[i, 0] = math.nextafter(xs[i] + s_lo[i] - sl, -math.inf)
            bk[i, 1] = math.nextafter(xs[i] + s_hi[i] + sl, math.inf)
        self.err_lo, self.err_hi = self._guess(l_lo, l_hi, margin)
        # end set, built with the computed (tighter) error bound
        cy1, fin, absc = self._end_terms(geo, l_lo, l_hi)
        extra = []
        for i in rn:
            rnd = _REL * (abs(xs[i]) + abs(cy1[i]) + y0mag[i] + _dot(te.integral_abs[i], absc)
                          + fin[i] + r * bu[i]) + _TINY
            e = fin[i] + rnd
            if last and self.time_err > 0:
                fmax = (abs(fs[i]) + _dot([abs(v) for v in amat[i]], ymax) + bu[i]
                        + max(abs(l_lo[i]), abs(l_hi[i])))
                e += fmax * self.time_err * 2.0
            extra.append(e)
        self.c = [xs[i] + cy1[i] for i in rn]
        n_g = g.shape[1]
        new = np.empty((n, n_g + m + n))
        new[:, :n_g] = gy1
        # the input r·B·ΔU: one generator per channel
        new[:, n_g:n_g + m] = [[fphi[i][l] * (r * u_rad[l]) for l in rm] for i in rn]
        new[:, n_g + m:] = [[extra[i] if i == j else 0.0 for j in rn] for i in rn]
        self.g = girard_reduce(new, self.reduce_to) if n_g + m + n > self.max_gens else new
        return ""

    @staticmethod
    def _guess(l_lo: list[float], l_hi: list[float], margin: float
               ) -> tuple[list[float], list[float]]:
        """A new assumed error box strictly containing [l_lo, l_hi]."""
        pads = [margin * max(abs(lo), abs(hi)) + 1e-15 for lo, hi in zip(l_lo, l_hi)]
        return ([lo - p for lo, p in zip(l_lo, pads)], [hi + p for hi, p in zip(l_hi, pads)])

    def _end_terms(self, geo: tuple, l_lo: list[float], l_hi: list[float]
                   ) -> tuple[list[float], list[float], list[float]]:
        """End-set center (y coords), its box terms and |constant input|, for error box [l]."""
        te, cy, r0rad, r1rad, s0, s1, ac0, bu, u_rad, hom, corr_hom, ecy, fs, _ = geo
        r, rn = self.r, range(self.n)
        l_c = [0.5 * (lo + hi) for lo, hi in zip(l_lo, l_hi)]
        l_r = [(0.5 * (hi - lo)) * (1.0 + _U2) for lo, hi in zip(l_lo, l_hi)]
        cconst = [fs[i] + l_c[i] for i in rn]
        absc = [abs(v) for v in cconst]
        cy1 = [ecy[i] + _dot(te.integral[i], cconst) for i in rn]
        vabs = [bu[i] + l_r[i] for i in rn]
        fin = [hom[i] + _dot(te.integral_rad[i], absc) + r * l_r[i] + _dot(te.input_higher[i], vabs)
               for i in rn]
        return cy1, fin, absc

    def _interval_set(self, geo: tuple, err_lo: list[float], err_hi: list[float]
                      ) -> tuple[list[float], list[float], list[float], list[float]]:
        """Box (y coords) of the time-interval set and the range of Δφ_l per channel, assuming
        error [err]."""
        te, cy, r0rad, r1rad, s0, s1, ac0, bu, u_rad, hom, corr_hom, ecy, fs, y0mag = geo
        r, rn = self.r, range(self.n)
        cy1, fin, absc = self._end_terms(geo, err_lo, err_hi)
        ti = [fin[i] + corr_hom[i] + _dot(te.corr_input[i], absc) + r * bu[i] for i in rn]
        mag = [abs(cy[i]) + abs(cy1[i]) + r0rad[i] + r1rad[i] + ti[i] + y0mag[i]
               + _dot(te.integral_abs[i], absc) for i in rn]
        ti = [ti[i] + _REL * mag[i] + _TINY for i in rn]
        s_lo = [min(cy[i] - r0rad[i], cy1[i] - r1rad[i]) - ti[i] for i in rn]
        s_hi = [max(cy[i] + r0rad[i], cy1[i] + r1rad[i]) + ti[i] for i in rn]
        d_lo, d_hi = [], []
        for l in range(self.m):
            a_l, abs_a = self.a[l], self.abs_a[l]
            ac1 = _dot(a_l, cy1)
            ext = (_dot(abs_a, ti) + u_rad[l] + _REL * (_dot(abs_a, mag) + s0[l] + s1[l])
                   + _TINY)
            d_lo.append(min(ac0[l] - s0[l], ac1 - s1[l]) - ext)
            d_hi.append(max(ac0[l] + s0[l], ac1 + s1[l]) + ext)
        return s_lo, s_hi, d_lo, d_hi
