"""The stepping loop of ``reach_step``: conservative linearization, one 0.01 s step at a time.

Method and soundness argument: see ``reach.engine.reach_step.reachability`` (Althoff, Stursberg, Buss,
CDC 2008; CORA ``linReach``). This module is the hot loop, with the Taylor enclosure of each
step's linear part (:func:`taylor_enclosure`): n-vectors and n×n matrices are Python floats
(numpy's per-call cost would dominate for n = 2), the generator matrix is numpy.

Rounding: every float result that enters a set gets 1e-12 (``_REL``) times the magnitudes that
produced it added to a box term. Each quantity here comes from at most a few hundred flops of
relative error 2^-53 each, and sums of at most 4000 generators (checked by the caller), so the
accumulated rounding error is below 1e-12 of those magnitudes; ``_TINY`` covers underflow.

Glossary: c, g = center and generators of the current set R₀; x*, φ* = linearization point
(``xs``, ``phis``); y = x - x*; s_lo/s_hi = box of the time-interval set in y; err = assumed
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
                 region: np.ndarray | None) -> None:
        self.plant, self.opt = plant, options
        self.region = None if region is None else region.tolist()
        self.k_steps, self.r = k_steps, r
        self.time_err = float(Fraction(r) * k_steps - Fraction(horizon_s)) * (1 + 1e-9)
        self.coef = TaylorCoefficients.make(r, options.taylor_terms)
        self.n = n = box0.shape[0]
        self.a = [float(v) for v in model.slope]
        self.abs_a = [abs(v) for v in self.a]
        self.b = model.intercept
        u_lo, u_hi = model.residual_bounds
        self.u_mid = 0.5 * (u_lo + u_hi)
        self.u_rad = float(np.nextafter(max(u_hi - self.u_mid, self.u_mid - u_lo), np.inf))
        z0 = Zonotope.from_box(box0)
        self.c, self.g = z0.center.tolist(), z0.generators
        self.q = np.zeros((2 * n + 2, n))
        self.q[:n] = np.eye(n)
        self.q[n] = self.a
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
        plant, a, r, n = self.plant, self.a, self.r, self.n
        rn = range(n)
        c, g = self.c, self.g
        fc = plant.value_and_jacobian(c, _dot(a, c) + self.b + self.u_mid)[0]
        xs = [c[i] + fc[i] * (0.5 * r) for i in rn]
        if not all(math.isfinite(v) for v in xs):
            xs = list(c)
        phis = _dot(a, xs) + self.b + self.u_mid
        fs, fx, fphi = plant.value_and_jacobian(xs, phis)
        amat = [[fx[i][j] + fphi[i] * a[j] for j in rn] for i in rn]
        if not all(math.isfinite(v) for row in amat for v in row) or not all(
                math.isfinite(v) for v in fs):
            return "linearization point outside the plant's domain"
        te = taylor_enclosure(amat, self.coef)
        if te is None:
            return "‖A‖·r too large for the Taylor remainder bound"
        # generator-side quantities, one matmul: rows I, a, e^{Ar}, a·e^{Ar}
        q = self.q
        ex = te.exp_list
        q[n + 1:] = ex + [[_dot(a, [ex[i][j] for i in rn]) for j in rn]]
        qg = q @ g
        fac = 1.0 + (g.shape[1] + 2) * _U2
        sums = (np.abs(qg).sum(axis=1) * fac).tolist()
        r0rad, s0, r1rad, s1 = sums[:n], sums[n], sums[n + 1:2 * n + 1], sums[2 * n + 1]
        gy1 = qg[n + 1:2 * n + 1]
        cy = [c[i] - xs[i] for i in rn]
        y0abs = [abs(cy[i]) + r0rad[i] for i in rn]
        hom = _mv(te.exp_rad, y0abs)
        corr_hom = _mv(te.corr_state, y0abs)
        ecy = _mv(te.exp_list, cy)
        ac0 = _dot(a, cy)
        # Δu radius, with the rounding of φ* = a·x* + b + u* folded in
        u_rad = self.u_rad + _REL * (_dot(self.abs_a, [abs(v) for v in xs]) + abs(self.b)
                                     + abs(self.u_mid) + abs(phis)) + _TINY
        abs_b = [abs(v) for v in fphi]
        bu = [abs_b[i] * u_rad for i in rn]
        lin_mag = [1.0 + abs(fs[i]) + (abs_b[i] + 1.0) * u_rad for i in rn]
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
            w_lo.append(phis + min(dphi_lo, 0.0) - _REL * (abs(phis) + abs(dphi_lo)) - _TINY)
            w_hi.append(phis + max(dphi_hi, 0.0) + _REL * (abs(phis) + abs(dphi_hi)) + _TINY)
            hb = plant.hessian_bounds(w_lo, w_hi)
            l_lo, l_hi = lagrange_remainder(hb, n, s_lo + [dphi_lo], s_hi + [dphi_hi])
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
        m = g.shape[1]
        new = np.empty((n, m + 1 + n))
        new[:, :m] = gy1
        new[:, m] = [fphi[i] * (r * u_rad) for i in rn]
        new[:, m + 1:] = [[extra[i] if i == j else 0.0 for j in rn] for i in rn]
        self.g = girard_reduce(new, self.reduce_to) if m + 1 + n > self.max_gens else new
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
                      ) -> tuple[list[float], list[float], float, float]:
        """Box (y coords) of the time-interval set and the range of Δφ, assuming error [err]."""
        te, cy, r0rad, r1rad, s0, s1, ac0, bu, u_rad, hom, corr_hom, ecy, fs, y0mag = geo
        r, rn = self.r, range(self.n)
        cy1, fin, absc = self._end_terms(geo, err_lo, err_hi)
        ti = [fin[i] + corr_hom[i] + _dot(te.corr_input[i], absc) + r * bu[i] for i in rn]
        mag = [abs(cy[i]) + abs(cy1[i]) + r0rad[i] + r1rad[i] + ti[i] + y0mag[i]
               + _dot(te.integral_abs[i], absc) for i in rn]
        ti = [ti[i] + _REL * mag[i] + _TINY for i in rn]
        s_lo = [min(cy[i] - r0rad[i], cy1[i] - r1rad[i]) - ti[i] for i in rn]
        s_hi = [max(cy[i] + r0rad[i], cy1[i] + r1rad[i]) + ti[i] for i in rn]
        ac1 = _dot(self.a, cy1)
        ext = _dot(self.abs_a, ti) + u_rad + _REL * (_dot(self.abs_a, mag) + s0 + s1) + _TINY
        return s_lo, s_hi, min(ac0 - s0, ac1 - s1) - ext, max(ac0 + s0, ac1 + s1) + ext
