"""How much of an outcome's spread over designs is the designs', and how much is the replicates'
(mixture plans): the ceiling on how well any surrogate can track a noisy simulator.

One-way random-effects ANOVA over designs i = 1..g, each with n_i replicate runs y_ij:

    MSB = sum_i n_i (ybar_i - ybar)^2 / (g - 1),   MSW = sum_ij (y_ij - ybar_i)^2 / (N - g),
    F = MSB / MSW  (p from F(g - 1, N - g): do the designs differ at all beyond the replicates?),
    n0 = (N - sum_i n_i^2 / N) / (g - 1)   (the effective replicates per design when unbalanced),
    ICC = (MSB - MSW) / (MSB + (n0 - 1) MSW)   (share of one run's variance that is the design's),

clipped at 0 (a negative estimate means no design variance is detectable). The reliability of a
design's mean over k replicates is Spearman-Brown's R_k = k ICC / (1 + (k - 1) ICC); a surrogate
that knew each design's true mean exactly would correlate with the k-replicate means at
sqrt(R_k) at best (the attenuation ceiling; Spearman 1904, Shrout & Fleiss 1979 ICC(1)).

Beside it, model-free: the split-half rank agreement, Spearman's rho between two different
replicates' outcomes over the designs that have both, averaged over the replicate pairs — what
an independent repeat of the campaign would reproduce of the designs' ordering.
"""
from __future__ import annotations

import itertools
import math

import numpy as np


def reliability(groups, k: int | None = None) -> dict:
    """Random-effects ANOVA of ``groups`` (a list of per-design lists of replicate outcomes;
    designs with fewer than 2 replicates are left out) and the tracking ceiling.

    Returns ``designs`` g, ``runs`` N, ``F``, ``p`` (None when MSW = 0), ``icc`` (clipped at 0),
    ``n0``, ``k`` (the replicates per design mean the ceiling is for: ``k`` or the median n_i),
    ``reliability_of_mean`` R_k, ``ceiling`` sqrt(R_k), ``split_half_rho`` (mean Spearman rho over
    replicate index pairs (a, b), replicate order as given; None with fewer than 3 designs holding
    both), ``sd_within`` sqrt(MSW) and ``sd_between`` (sqrt of the design variance component,
    clipped at 0)."""
    from scipy.stats import f as f_dist, spearmanr
    gs = [np.asarray(g, float) for g in groups if len(g) >= 2]
    g = len(gs)
    if g < 2:
        raise ValueError(f"reliability needs at least 2 designs with 2 or more replicates each, got {g}")
    n = np.array([x.size for x in gs], float)
    N = float(n.sum())
    means = np.array([x.mean() for x in gs])
    grand = float(np.sum(n * means) / N)
    msb = float(np.sum(n * (means - grand) ** 2) / (g - 1))
    msw = float(sum(np.sum((x - x.mean()) ** 2) for x in gs) / (N - g))
    n0 = float((N - np.sum(n ** 2) / N) / (g - 1))
    if msw > 0:
        F = msb / msw
        p = float(f_dist.sf(F, g - 1, N - g))
    else:
        F, p = None, None
    denom = msb + (n0 - 1.0) * msw
    icc = max(0.0, (msb - msw) / denom) if denom > 0 else 0.0
    kk = int(k if k is not None else np.median(n))
    rk = kk * icc / (1.0 + (kk - 1.0) * icc) if icc > 0 else 0.0
    rhos = []
    for a, b in itertools.combinations(range(int(n.max())), 2):
        pairs = [(x[a], x[b]) for x in gs if x.size > b]
        if len(pairs) >= 3:
            r = spearmanr([u for u, _ in pairs], [v for _, v in pairs]).statistic
            if np.isfinite(r):
                rhos.append(float(r))
    return {"designs": g, "runs": int(N), "F": F, "p": p, "icc": icc, "n0": n0, "k": kk,
            "reliability_of_mean": rk, "ceiling": math.sqrt(rk), "split_half_rho": float(np.mean(rhos)) if rhos else None,
            "sd_within": math.sqrt(msw), "sd_between": math.sqrt(max(0.0, (msb - msw) / n0))}
