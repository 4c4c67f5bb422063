"""Second-order response-surface models (full quadratic OLS) with Design-Expert-style ANOVA.

Model (coded factors x_1..x_k in [-1, 1], response optionally transformed, y' = T(y)):

    y' = b0 + sum_i b_i x_i + sum_{i<j} b_ij x_i x_j + sum_i b_ii x_i^2 + e

fitted by ordinary least squares, b = (X'X)^-1 X'y', X of shape (n_runs, p).
ANOVA (Myers & Montgomery, *Response Surface Methodology*, 3rd ed., ch. 2-3):

* model SS = SST - SSE on p-1 df, SST = sum (y' - mean y')^2 on n-1 df;
* per-term SS: "partial" (Type III, Design Expert's default) = increase of SSE
  when that term alone is dropped, = b_j^2 / [(X'X)^-1]_jj; or "sequential"
  (Type I) in term order.  For a Box–Behnken design the linear and
  interaction columns are orthogonal, so both agree except for the squares;
* F = MS_term / MS_residual;
* residual split into pure error (within groups of runs at identical
  settings) and lack of fit (the rest), F_lof = MS_lof / MS_pe;
* R^2 = 1 - SSE/SST, adj R^2 = 1 - (SSE/df_res)/(SST/(n-1)),
  predicted R^2 = 1 - PRESS/SST, PRESS = sum (e_i / (1 - h_ii))^2.

All statistics are on the transformed scale (as Design Expert reports them);
``predict`` back-transforms to the response's own scale.

Transforms: none, sqrt, log (natural), log10, inverse (1/y), inv_sqrt
(1/sqrt y), power:LAMBDA (y^lambda; lambda = 0 means log), and ``auto``:
Box–Cox (Box & Cox 1964) — lambda-hat maximises the profile likelihood of the
full model, i.e. minimises SSE of the geometric-mean-scaled response
w = (y^lam - 1)/(lam * g^(lam-1)) (w = g ln y at 0) over lam in [-3, 3];
the approximate 95 % interval is {lam: SSE(lam) <= SSE_min (1 + t^2_{0.025,df}/df)}
(Montgomery, *Design and Analysis of Experiments*, sec. 15.1).  If the interval
contains 1, no transform is chosen; otherwise the standard lambda in
{-3, -2, -1, -0.5, 0, 0.5, 2, 3} nearest lambda-hat.

CLI: ``python -m design.rsm DATA.csv --factors A,B,C --responses G1,G2
--ranges A=70:150,B=1:5,C=0:10 --goal G1=min,G2=min [--transform G2=inv_sqrt]
[--json] [--plots DIR]``; DATA.csv holds factors in natural units.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import dataclass, field, replace
from itertools import combinations
from typing import Sequence

import numpy as np
from scipy import stats

from .doe import natural_to_coded, parse_ranges

__all__ = [
    "Transform", "get_transform", "boxcox_choice", "quadratic_terms", "term_matrix",
    "RSMModel", "fit_rsm", "reduce_model", "bootstrap_optimum", "bootstrap_summary", "load_design_csv", "main",
]

# ---------------------------------------------------------------- transforms
_STANDARD_LAMBDAS = (-3.0, -2.0, -1.0, -0.5, 0.0, 0.5, 2.0, 3.0)
_NAMED = {"none": 1.0, "sqrt": 0.5, "log": 0.0, "inverse": -1.0, "inv_sqrt": -0.5}


@dataclass(frozen=True)
class Transform:
    """Power-family response transform y' = y^lam (lam = 0: ln y; 'log10': log10 y)."""
    name: str
    lam: float

    def check(self, y, column: str = "response") -> None:
        y = np.asarray(y, dtype=float)
        bad = np.flatnonzero(y <= 0) if (self.lam <= 0 or self.name == "log10") else np.flatnonzero(y < 0)
        if self.name != "none" and bad.size:
            raise ValueError(f"row {bad[0] + 1}, column {column!r}: value {y[bad[0]]} not allowed "
                             f"by transform {self.name!r}")

    def forward(self, y):
        y = np.asarray(y, dtype=float)
        if self.name == "log10":
            return np.log10(y)
        return np.log(y) if self.lam == 0 else y ** self.lam

    def inverse(self, yt):
        yt = np.asarray(yt, dtype=float)
        if self.name == "log10":
            return 10.0 ** yt
        if self.lam == 0:
            return np.exp(yt)
        with np.errstate(invalid="ignore", divide="ignore"):
            if self.lam == 1:
                return yt
            return np.where(yt > 0, yt, np.nan) ** (1.0 / self.lam)

    def label(self, y: str) -> str:
        return {"none": y, "sqrt": f"sqrt({y})", "log": f"ln({y})", "log10": f"log10({y})",
                "inverse": f"1/{y}", "inv_sqrt": f"1/sqrt({y})"}.get(self.name, f"{y}^{self.lam:g}")


def get_transform(spec: str | float | Transform) -> Transform:
    """'none'|'sqrt'|'log'|'ln'|'log10'|'inverse'|'inv'|'inv_sqrt'|'power:LAM'|float."""
    if isinstance(spec, Transform):
        return spec
    if isinstance(spec, (int, float)):
        lam = float(spec)
    else:
        s = spec.strip().lower()
        s = {"ln": "log", "inv": "inverse", "invsqrt": "inv_sqrt", "inverse_sqrt": "inv_sqrt"}.get(s, s)
        if s == "log10":
            return Transform("log10", 0.0)
        if s in _NAMED:
            return Transform(s, _NAMED[s])
        if s.startswith("power"):
            try:
                lam = float(s.split(":", 1)[1] if ":" in s else s.split("=", 1)[1])
            except (IndexError, ValueError):
                raise ValueError(f"bad transform {spec!r}: expected power:LAMBDA") from None
        else:
            raise ValueError(f"unknown transform {spec!r}")
    for name, v in _NAMED.items():
        if np.isclose(lam, v):
            return Transform(name, v)
    return Transform("power", lam)


def boxcox_choice(y, X, alpha: float = 0.05, lams=np.linspace(-3, 3, 601)):
    """Box–Cox choice for response y (shape (n,)) under model matrix X (n, p).

    Returns (Transform, info) with info = {"lambda_hat", "ci": [lo, hi], "criterion"}."""
    y = np.asarray(y, dtype=float)
    if np.any(y <= 0):
        return Transform("none", 1.0), {"lambda_hat": None, "ci": None,
                                        "criterion": "Box-Cox needs y > 0; no transform"}
    g = np.exp(np.mean(np.log(y)))
    sse = np.empty(len(lams))
    for i, lam in enumerate(lams):
        w = g * np.log(y) if abs(lam) < 1e-12 else (y ** lam - 1) / (lam * g ** (lam - 1))
        r = w - X @ np.linalg.lstsq(X, w, rcond=None)[0]
        sse[i] = r @ r
    df = len(y) - np.linalg.matrix_rank(X)
    i = int(np.argmin(sse))
    thr = sse[i] * (1 + stats.t.ppf(1 - alpha / 2, df) ** 2 / df)
    inside = lams[sse <= thr]
    lo, hi = float(inside.min()), float(inside.max())
    lam_hat = float(lams[i])
    if lo <= 1 <= hi:
        chosen = 1.0
    else:
        chosen = min(_STANDARD_LAMBDAS, key=lambda v: abs(v - lam_hat))
    info = {"lambda_hat": lam_hat, "ci": [lo, hi],
            "criterion": "Box-Cox profile likelihood (min SSE of geometric-mean-scaled y); "
                         f"{int((1 - alpha) * 100)}% CI; none if CI contains 1, else nearest standard lambda"}
    return get_transform(chosen), info


# ---------------------------------------------------------------- model terms
def _pair(a: str, b: str) -> str:
    return a + b if len(a) == 1 and len(b) == 1 else f"{a}*{b}"


def _sq(a: str) -> str:
    return a + "2" if len(a) == 1 else f"{a}^2"


def quadratic_terms(factors: Sequence[str]) -> list[str]:
    """Full quadratic terms in Design Expert order, e.g. A,B,C,AB,AC,BC,A2,B2,C2."""
    return list(factors) + [_pair(a, b) for a, b in combinations(factors, 2)] + [_sq(a) for a in factors]


def _term_parts(term: str, factors: Sequence[str]) -> tuple[int, ...]:
    idx = {f: i for i, f in enumerate(factors)}
    if term in idx:
        return (idx[term],)
    for a in factors:
        if term == _sq(a):
            return (idx[a], idx[a])
    for a, b in combinations(factors, 2):
        if term == _pair(a, b):
            return (idx[a], idx[b])
    raise ValueError(f"unknown model term {term!r} for factors {list(factors)}")


def term_matrix(coded, factors: Sequence[str], terms: Sequence[str]) -> np.ndarray:
    """Model matrix, shape (n, 1 + len(terms)), first column the intercept."""
    x = np.atleast_2d(np.asarray(coded, dtype=float))
    cols = [np.ones(len(x))]
    for t in terms:
        cols.append(np.prod(x[:, list(_term_parts(t, factors))], axis=1))
    return np.column_stack(cols)


def _parents(term: str, factors: Sequence[str]) -> set[str]:
    parts = _term_parts(term, factors)
    return set() if len(parts) == 1 else {factors[i] for i in parts}


# ---------------------------------------------------------------- fitting
def _row(ss, df, ms_den=None, df_den=None):
    out = {"ss": float(ss), "df": int(df), "F": None, "p": None}
    if ms_den is not None and df > 0 and ms_den > 0:
        F = (ss / df) / ms_den
        out["F"], out["p"] = float(F), float(stats.f.sf(F, df, df_den))
    return out


@dataclass
class RSMModel:
    """A fitted (possibly reduced) quadratic model; statistics on the transformed scale."""
    factors: list[str]
    terms: list[str]
    transform: Transform
    coef: np.ndarray            # (1 + len(terms),), intercept first, coded scale
    se: np.ndarray              # (1 + len(terms),)
    anova: dict
    r2: float
    adj_r2: float
    pred_r2: float
    residuals: np.ndarray       # (n,) transformed scale
    leverage: np.ndarray        # (n,)
    mse: float
    info: dict = field(default_factory=dict)
    cov: np.ndarray | None = None  # (1 + len(terms),) * 2, mse (X'X)^-1: the coefficients' covariance

    def predict(self, coded, scale: str = "natural") -> np.ndarray:
        """coded: (n, k) or (k,). scale 'natural' back-transforms, 'transformed' does not."""
        yt = term_matrix(coded, self.factors, self.terms) @ self.coef
        return self.transform.inverse(yt) if scale == "natural" else yt

    def gradient(self, coded) -> tuple[np.ndarray, np.ndarray]:
        """The surface's gradient per coded unit at ``coded`` (k,) on the transformed scale, and its
        standard error from the coefficients' covariance: g = J b, se = sqrt(diag(J cov J')), J (k, p)
        the model row's derivative (d/dx_i of the term prod_j x_j is the sum over the factors equal
        to i of the product of the others; at the centre of a full quadratic g is the linear
        coefficients). Returns ((k,), (k,))."""
        if self.cov is None:
            raise ValueError("gradient: the model carries no coefficient covariance (fit it with fit_rsm)")
        x = np.asarray(coded, dtype=float).reshape(-1)
        k = len(self.factors)
        if x.shape != (k,):
            raise ValueError(f"coded: one point of {k} factors, got shape {np.shape(coded)}")
        J = np.zeros((k, 1 + len(self.terms)))
        for col, t in enumerate(self.terms, start=1):
            parts = _term_parts(t, self.factors)
            for pos, i in enumerate(parts):
                J[i, col] += np.prod([x[j] for q, j in enumerate(parts) if q != pos])
        g = J @ self.coef
        return g, np.sqrt(np.einsum("ip,pq,iq->i", J, self.cov, J))

    def coefficients(self) -> dict:
        df = self.anova["residual"]["df"]
        out = {}
        for name, b, s in zip(["Intercept"] + self.terms, self.coef, self.se):
            t = b / s if s > 0 else np.inf
            out[name] = {"estimate": float(b), "se": float(s), "t": float(t),
                         "p": float(2 * stats.t.sf(abs(t), df)) if df > 0 else None}
        return out

    def equation(self, response: str = "y", digits: int = 3) -> str:
        s = f"{self.transform.label(response)} = {self.coef[0]:.{digits}g}"
        for t, b in zip(self.terms, self.coef[1:]):
            s += f" {'-' if b < 0 else '+'} {abs(b):.{digits}g}*{t}"
        return s

    def to_dict(self, response: str = "y") -> dict:
        return {"transform": self.transform.name if self.transform.name != "power"
                else f"power:{self.transform.lam:g}",
                "terms": self.terms, "r2": self.r2, "adj_r2": self.adj_r2, "pred_r2": self.pred_r2,
                "coefficients": self.coefficients(), "anova": self.anova,
                "equation": self.equation(response), **({"info": self.info} if self.info else {})}


def fit_rsm(coded, y, factors: Sequence[str], terms: Sequence[str] | None = None,
            transform="none", ss_type: str = "partial", response: str = "response") -> RSMModel:
    """OLS fit of y (n,) on coded factors (n, k). transform: spec, Transform or 'auto';
    ``response`` names the column in error messages."""
    x = np.atleast_2d(np.asarray(coded, dtype=float))
    y = np.asarray(y, dtype=float)
    factors = list(factors)
    terms = quadratic_terms(factors) if terms is None else list(terms)
    X = term_matrix(x, factors, terms)
    n, p = X.shape
    if n <= p:
        raise ValueError(f"{n} runs but the model has {p} coefficients "
                         f"(intercept + {len(terms)} terms); need more runs than coefficients")
    if np.linalg.matrix_rank(X) < p:
        raise ValueError("model matrix is rank deficient: the design cannot estimate all terms")
    info = {}
    if isinstance(transform, str) and transform.strip().lower() == "auto":
        tr, info = boxcox_choice(y, term_matrix(x, factors, quadratic_terms(factors)))
        info = {"boxcox": info}
    else:
        tr = get_transform(transform)
    tr.check(y, response)
    yt = tr.forward(y)

    XtXi = np.linalg.inv(X.T @ X)
    b = XtXi @ X.T @ yt
    e = yt - X @ b
    sse = float(e @ e)
    sst = float(((yt - yt.mean()) ** 2).sum())
    df_res = n - p
    mse = sse / df_res
    h = np.einsum("ij,jk,ik->i", X, XtXi, X)

    anova = {"model": _row(sst - sse, p - 1, mse, df_res)}
    if ss_type == "partial":
        for j, t in enumerate(terms, start=1):
            anova[t] = _row(b[j] ** 2 / XtXi[j, j], 1, mse, df_res)
    elif ss_type == "sequential":
        prev = sst
        for j, t in enumerate(terms, start=1):
            Xj = X[:, : j + 1]
            r = yt - Xj @ np.linalg.lstsq(Xj, yt, rcond=None)[0]
            anova[t] = _row(prev - r @ r, 1, mse, df_res)
            prev = float(r @ r)
    else:
        raise ValueError(f"ss_type must be 'partial' or 'sequential', got {ss_type!r}")

    # pure error from replicated settings
    keys = [tuple(np.round(r, 9)) for r in x]
    groups: dict = {}
    for i, kk in enumerate(keys):
        groups.setdefault(kk, []).append(i)
    ss_pe = sum(float(((yt[g] - yt[g].mean()) ** 2).sum()) for g in groups.values())
    df_pe = sum(len(g) - 1 for g in groups.values())
    anova["residual"] = _row(sse, df_res)
    df_lof = df_res - df_pe
    if df_pe > 0 and df_lof > 0:
        anova["lack_of_fit"] = _row(sse - ss_pe, df_lof, ss_pe / df_pe, df_pe)
        anova["pure_error"] = _row(ss_pe, df_pe)
    anova["total"] = _row(sst, n - 1)

    press = float(((e / (1 - h)) ** 2).sum()) if np.all(h < 1 - 1e-12) else np.nan
    return RSMModel(factors, terms, tr, b, np.sqrt(np.diag(XtXi) * mse), anova,
                    r2=1 - sse / sst, adj_r2=1 - mse / (sst / (n - 1)), pred_r2=1 - press / sst,
                    residuals=e, leverage=h, mse=mse, info=info, cov=XtXi * mse)


def bootstrap_optimum(models, coded, goals, bounds, names: Sequence[str], n_boot: int = 200, seed: int = 0,
                      grid: int = 21, starts: int = 10) -> dict:
    """How far the desirability optimum of fitted surfaces moves when the campaign is re-run:
    a residual bootstrap (Davison & Hinkley 1997, *Bootstrap Methods and their Application*,
    Algorithm 6.3) of every response's surface at once.

    models: response -> ``RSMModel`` fitted on the same runs ``coded`` (n, k), in the same
    order; goals: response -> ``desirability.Goal`` (held fixed: only the surfaces move);
    bounds: k natural (low, high). Per draw b = 1..n_boot, with the modified residuals
    r_i = e_i / sqrt(1 - h_ii) of each model centred on their mean, one set of run indices
    i*_1..i*_n drawn with replacement (shared by the responses, which keeps their correlation
    over runs), y*_i = yhat_i + r_{i*_i} (on the model's transformed scale), the same terms
    refitted by OLS and ``desirability.optimize`` run on the refitted surfaces.

    Returns {"n_boot", "seed", "optima": (n_boot, k) natural, "desirability": (n_boot,), "base":
    the optimum of ``models`` themselves (``optimize``'s dict), "distance": (n_boot,) coded
    Euclidean distance of each draw's optimum from the base optimum}. A run with h_ii = 1 (a
    setting the fit passes through exactly) gets residual 0. ``n_boot`` must be >= 1."""
    from .desirability import optimize
    if int(n_boot) < 1:
        raise ValueError(f"n_boot: {n_boot} must be >= 1")
    keys = list(goals)
    x = np.atleast_2d(np.asarray(coded, dtype=float))
    bounds = [tuple(map(float, b)) for b in bounds]
    to_coded = lambda xn: natural_to_coded(np.atleast_2d(xn), bounds)

    def surfaces(ms):
        return {r: (lambda m: (lambda xn: m.predict(to_coded(xn))))(ms[r]) for r in keys}

    base = optimize(surfaces(models), goals, bounds, names=names, grid=grid, starts=starts)
    X = {r: term_matrix(x, models[r].factors, models[r].terms) for r in keys}
    fitted = {r: models[r].predict(x, scale="transformed") for r in keys}
    resid = {}
    for r in keys:
        m = models[r]
        if len(m.residuals) != len(x):
            raise ValueError(f"models[{r!r}]: fitted on {len(m.residuals)} runs, coded has {len(x)}")
        lev = np.clip(m.leverage, 0.0, 1.0)
        mod = np.where(lev < 1 - 1e-12, m.residuals / np.sqrt(np.where(lev < 1 - 1e-12, 1.0 - lev, 1.0)), 0.0)
        resid[r] = mod - mod.mean()
    rng = np.random.default_rng(seed)
    n = len(x)
    optima, D = np.empty((int(n_boot), len(bounds))), np.empty(int(n_boot))
    for b in range(int(n_boot)):
        idx = rng.integers(0, n, n)
        ms = {}
        for r in keys:
            ystar = fitted[r] + resid[r][idx]
            coef = np.linalg.lstsq(X[r], ystar, rcond=None)[0]
            ms[r] = replace(models[r], coef=coef)
        o = optimize(surfaces(ms), goals, bounds, names=names, grid=grid, starts=starts)
        optima[b] = [o[f] for f in names]
        D[b] = o["desirability"]
    base_c = to_coded(np.array([[base[f] for f in names]]))[0]
    dist = np.linalg.norm(to_coded(optima) - base_c, axis=1)
    return {"n_boot": int(n_boot), "seed": int(seed), "optima": optima, "desirability": D, "base": base,
            "distance": dist}


def bootstrap_summary(bo: dict, bounds, names: Sequence[str], points: dict | None = None) -> dict:
    """Plain-JSON summary of ``bootstrap_optimum``'s result ``bo``: per factor the base optimum,
    the draws' median and 5-95 % range and the share of draws at each bound (within 1e-6 coded);
    the draws' coded distance from the base optimum (median, 90 % quantile) and their
    desirability on their own surfaces; for each named natural design in ``points`` its coded
    distance from the base optimum and the share of draws at least that far from it (a design
    with a large share lies inside the optimum's own resampling scatter); and the draws
    themselves (``optima``, natural, n_boot x k)."""
    bounds = [tuple(map(float, b)) for b in bounds]
    opt = np.asarray(bo["optima"], float)
    coded = natural_to_coded(opt, bounds)
    base = np.array([bo["base"][f] for f in names], float)
    base_c = natural_to_coded(base[None, :], bounds)[0]
    dist = np.asarray(bo["distance"], float)
    q = lambda v, a: float(np.quantile(v, a))
    factors = {}
    for j, f in enumerate(names):
        factors[f] = {"base": float(base[j]), "median": q(opt[:, j], 0.5), "p05": q(opt[:, j], 0.05),
                      "p95": q(opt[:, j], 0.95), "at_low": float(np.mean(coded[:, j] <= -1 + 1e-6)),
                      "at_high": float(np.mean(coded[:, j] >= 1 - 1e-6))}
    out = {"n_boot": int(bo["n_boot"]), "seed": int(bo["seed"]),
           "method": "residual bootstrap of every surface at once (shared run indices, leverage-adjusted "
                     "residuals), goals held fixed (design.rsm.bootstrap_optimum)",
           "factors": factors,
           "distance": {"median": q(dist, 0.5), "p90": q(dist, 0.9)},
           "desirability": {"base": float(bo["base"]["desirability"]), "median": q(bo["desirability"], 0.5),
                            "p05": q(bo["desirability"], 0.05), "p95": q(bo["desirability"], 0.95)},
           "points": {}, "optima": [[float(v) for v in row] for row in opt]}
    for name, xn in (points or {}).items():
        d = float(np.linalg.norm(natural_to_coded(np.asarray(xn, float)[None, :], bounds)[0] - base_c))
        out["points"][name] = {"design": [float(v) for v in xn], "distance": d,
                               "share_as_far": float(np.mean(dist >= d))}
    return out


def reduce_model(coded, y, factors: Sequence[str], transform="none", alpha: float = 0.05,
                 hierarchical: bool = True, ss_type: str = "partial", method: str = "backward") -> RSMModel:
    """Reduced model without non-significant terms, refitted by OLS.

    method 'backward': repeatedly drop the term with the largest p > alpha and refit
    (stepwise backward elimination).  method 'oneshot': drop at once every term with
    p > alpha in the full-model ANOVA (what papers usually do "after eliminating
    non-significant factors").  With ``hierarchical`` a main effect stays while any
    AB or A2 term containing it stays."""
    if method not in ("backward", "oneshot"):
        raise ValueError(f"method must be 'backward' or 'oneshot', got {method!r}")
    terms = quadratic_terms(factors)
    if isinstance(transform, str) and transform.strip().lower() == "auto":
        transform = fit_rsm(coded, y, factors, transform="auto").transform

    def keep_needed(ts):
        needed = set().union(*(_parents(t, factors) for t in ts)) if hierarchical else set()
        return needed

    while True:
        m = fit_rsm(coded, y, factors, terms, transform, ss_type)
        needed = keep_needed(terms)
        cand = [(m.anova[t]["p"], t) for t in terms if t not in needed and m.anova[t]["p"] > alpha]
        if not cand:
            break
        if method == "backward":
            terms.remove(max(cand)[1])
            continue
        kept = [t for t in terms if m.anova[t]["p"] <= alpha]
        needed = keep_needed(kept)
        terms = [t for t in terms if t in kept or t in needed]
        m = fit_rsm(coded, y, factors, terms, transform, ss_type)
        break
    m.info["reduction"] = {"alpha": alpha, "hierarchical": hierarchical, "method": method}
    return m


# ---------------------------------------------------------------- input
def load_design_csv(path, factors: Sequence[str], responses: Sequence[str], ranges: dict | None = None):
    """Read a CSV of runs.  Returns (natural (n, k), {response: (n,)}).

    Raises ValueError naming row (1 = first data row) and column for a missing
    column, an empty or non-numeric cell, or a factor value outside ``ranges``."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        reader.fieldnames = header
        for c in list(factors) + list(responses):
            if c not in header:
                raise ValueError(f"{path}: column {c!r} missing (columns: {header})")
        rows = list(reader)
    if not rows:
        raise ValueError(f"{path}: no data rows")
    cols = list(factors) + list(responses)
    data = np.empty((len(rows), len(cols)))
    for i, row in enumerate(rows, start=1):
        for j, c in enumerate(cols):
            cell = (row.get(c) or "").strip()
            try:
                data[i - 1, j] = float(cell)
            except ValueError:
                raise ValueError(f"{path}: row {i}, column {c!r}: {cell!r} is not a number") from None
            if not np.isfinite(data[i - 1, j]):
                raise ValueError(f"{path}: row {i}, column {c!r}: {cell!r} is not finite")
            if ranges and c in ranges:
                lo, hi = ranges[c]
                tol = 1e-9 * (hi - lo)
                if not lo - tol <= data[i - 1, j] <= hi + tol:
                    raise ValueError(f"{path}: row {i}, column {c!r}: {data[i - 1, j]:g} outside "
                                     f"range [{lo:g}, {hi:g}]")
    k = len(factors)
    return data[:, :k], {r: data[:, k + j] for j, r in enumerate(responses)}


# ---------------------------------------------------------------- CLI
def _kv(text: str | None) -> dict[str, str]:
    out = {}
    for item in filter(None, (s.strip() for s in (text or "").split(","))):
        if "=" not in item:
            raise ValueError(f"bad item {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _fmt_table(model: RSMModel, response: str) -> str:
    lines = [f"== {response}  (transform: {model.transform.label(response)})",
             f"{'source':<14}{'SS':>12}{'df':>4}{'F':>10}{'p':>9}"]
    for k, r in model.anova.items():
        F = "" if r["F"] is None else f"{r['F']:.4g}"
        p = "" if r["p"] is None else ("<0.0001" if r["p"] < 1e-4 else f"{r['p']:.4f}")
        lines.append(f"{k:<14}{r['ss']:>12.4g}{r['df']:>4}{F:>10}{p:>9}")
    lines.append(f"R2={model.r2:.4f} adjR2={model.adj_r2:.4f} predR2={model.pred_r2:.4f}")
    lines.append("full:    " + model.equation(response))
    return "\n".join(lines)


def run(args) -> dict:
    from .desirability import Goal, optimize

    factors = [s.strip() for s in args.factors.split(",") if s.strip()]
    responses = [s.strip() for s in args.responses.split(",") if s.strip()]
    ranges = parse_ranges(args.ranges)
    missing = [f for f in factors if f not in ranges]
    if missing:
        raise ValueError(f"--ranges lacks factor(s) {missing}")
    ranges = {f: ranges[f] for f in factors}
    natural, ys = load_design_csv(args.data, factors, responses, ranges)
    coded = natural_to_coded(natural, list(ranges.values()))
    transforms = _kv(args.transform)
    unknown = set(transforms) - set(responses)
    if unknown:
        raise ValueError(f"--transform names unknown response(s) {sorted(unknown)}")
    models, reduced, result = {}, {}, {"models": {}}
    for r in responses:
        tr = transforms.get(r, "none")
        models[r] = fit_rsm(coded, ys[r], factors, transform=tr, ss_type=args.ss_type, response=r)
        reduced[r] = reduce_model(coded, ys[r], factors, models[r].transform, alpha=args.alpha,
                                  ss_type=args.ss_type, method=args.reduce_method)
        d = models[r].to_dict(r)
        d["reduced"] = {k: v for k, v in reduced[r].to_dict(r).items() if k != "transform"}
        result["models"][r] = d
    goals = {}
    for r, spec in _kv(args.goal).items():
        if r not in responses:
            raise ValueError(f"--goal names unknown response {r!r}")
        goals[r] = Goal.parse(spec, observed=ys[r])
    weights = {k: float(v) for k, v in _kv(args.weights).items()}
    imps = {k: float(v) for k, v in _kv(args.importance).items()}
    for r in goals:
        goals[r].weight = weights.get(r, goals[r].weight)
        goals[r].importance = imps.get(r, goals[r].importance)
    use = reduced if args.optimize_on == "reduced" else models
    if goals:
        preds = {r: (lambda m: (lambda xn: m.predict(natural_to_coded(xn, list(ranges.values())))))(use[r])
                 for r in goals}
        opt = optimize(preds, goals, list(ranges.values()), names=factors)
        # report all responses at the optimum
        xc = natural_to_coded([opt[f] for f in factors], list(ranges.values()))
        for r in responses:
            opt[r] = float(use[r].predict(xc)[0])
        opt["model"] = args.optimize_on
        result["optimum"] = opt
    if args.plots:
        from . import plots
        result["plots"] = plots.all_plots(models, ranges, args.plots, hold="centre")
    result["_text"] = "\n\n".join(_fmt_table(models[r], r) + "\nreduced: " + reduced[r].equation(r)
                                  for r in responses)
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m design.rsm", description=__doc__.split("\n")[0])
    p.add_argument("data", help="CSV with factor columns in natural units and response columns")
    p.add_argument("--factors", required=True)
    p.add_argument("--responses", required=True)
    p.add_argument("--ranges", required=True, help="A=70:150,B=1:5,... (natural low:high = coded -1:+1)")
    p.add_argument("--goal", default="", help="G1=min,G2=max,G3=target:T[:LOW:HIGH]; min/max[:LOW:HIGH]")
    p.add_argument("--weights", default="", help="desirability weights, e.g. G1=1,G2=2")
    p.add_argument("--importance", default="", help="importances 1..5, e.g. G1=3,G2=3")
    p.add_argument("--transform", default="", help="G2=auto|none|sqrt|log|log10|inverse|inv_sqrt|power:L")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level for the reduced model")
    p.add_argument("--reduce-method", default="backward", choices=["backward", "oneshot"])
    p.add_argument("--ss-type", default="partial", choices=["partial", "sequential"])
    p.add_argument("--optimize-on", default="full", choices=["full", "reduced"])
    p.add_argument("--json", action="store_true")
    p.add_argument("--plots", default=None, help="directory for PNG plots")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        res = run(args)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = res.pop("_text")
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(text)
        if "optimum" in res:
            print("\noptimum: " + ", ".join(f"{k}={v:.4g}" for k, v in res["optimum"].items()
                                           if isinstance(v, float)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
