"""The paper's 10 env-measured costs in one compiled pass over envs (numba).

:func:`envs.paper_cost_terms` states each cost as a generic :mod:`torchrl_cmdp.transforms` term
(out-of-range fractions, a masked mean, norms…); evaluated one by one they are ~40 small torch
operations per control step, a few µs of dispatch each on arrays of a few hundred numbers — at
N = 64 about a tenth of the step (``benchmarks/results/env_throughput.md``). :func:`paper_costs`
computes the same ten numbers per env in one loop, reading the terms' own bounds; it is tested
against the terms (``tests/test_cost_kernel.py``). Comparisons run in the signals' dtype (as the
terms do, so the indicator costs are bit-equal); sums and norms in float64.
"""

from __future__ import annotations

import math

import numba

__all__ = ["paper_costs"]


def _finite(x) -> bool:
    for v in x:  # noqa: SIM110 (numba compiles a loop, not a generator in all())
        if not math.isfinite(v):
            return False
    return True


def _fraction_outside(x, lo, hi) -> float:
    c = 0
    for j in range(x.shape[0]):
        if x[j] < lo[j] or x[j] > hi[j]:
            c += 1
    return c / x.shape[0]


def _paper_costs(jp, jv, jt, bc, com, fc, dc, ov, fv, fcl, fh,
                 jp_lo, jp_hi, jv_lo, jv_hi, jt_lo, jt_hi, com_lo, com_hi, ov_scale, out):  # fmt: skip
    """Writes the costs of envs ``m`` (rows of every signal) into ``out[m, :10]`` in
    :data:`envs.constraints.ENV_CONSTRAINTS` order; returns ``False`` (and stops) at the first
    non-finite float signal, so the caller can let the terms apply their NaN policy."""
    M, nl = jp.shape[0], fc.shape[1]
    for m in range(M):
        finite = _finite(jp[m]) and _finite(jv[m]) and _finite(jt[m]) and _finite(com[m])
        finite = finite and _finite(ov[m]) and _finite(fcl[m]) and _finite(fh[m])
        for leg in range(nl):
            finite = finite and _finite(fv[m, leg])
        if not finite:
            return False
        out[m, 0] = _fraction_outside(jp[m], jp_lo, jp_hi)
        out[m, 1] = _fraction_outside(jv[m], jv_lo, jv_hi)
        out[m, 2] = _fraction_outside(jt[m], jt_lo, jt_hi)
        hit = False
        for b in range(bc.shape[1]):
            hit = hit or bc[m, b]
        out[m, 3] = 1.0 if hit else 0.0
        out[m, 4] = 1.0 if _fraction_outside(com[m], com_lo, com_hi) > 0 else 0.0
        mismatch, ortho, speed, n_contact, clearance = 0, 0.0, 0.0, 0, 0.0
        highest = -math.inf
        for leg in range(nl):
            if fc[m, leg] != dc[m, leg]:
                mismatch += 1
            if fc[m, leg]:
                n_contact += 1
                speed += math.sqrt(float(fv[m, leg, 0]) ** 2 + float(fv[m, leg, 1]) ** 2)
            clearance += fcl[m, leg]
            if fh[m, leg] > highest:
                highest = fh[m, leg]
        for k in range(ov.shape[1]):
            ortho += abs(ov[m, k])
        out[m, 5] = mismatch / nl
        out[m, 6] = ortho * ov_scale
        out[m, 7] = speed / max(n_contact, 1)
        out[m, 8] = -clearance / nl
        out[m, 9] = highest
    return True


_finite = numba.njit(cache=True, nogil=True, inline="always")(_finite)
_fraction_outside = numba.njit(cache=True, nogil=True, inline="always")(_fraction_outside)
paper_costs = numba.njit(cache=True, nogil=True)(_paper_costs)
