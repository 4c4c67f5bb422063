"""Plots for fitted response-surface models (matplotlib, Agg backend).

* :func:`surface_plot`: for one response, a 3-D surface (top row) and a contour
  map (bottom row) for every factor pair, the remaining factors held at a chosen
  level (default centre) — the layout of the seed paper's Fig. 18.
* :func:`horizon_figure`: a window gradient's mean +- sd over snapshots and its AD-vs-FD error
  against the window length H (issue 12's choice of H).
* :func:`normal_probability_plot`: externally studentized residuals
  t_i = e_i / sqrt(MSE_(i) (1 - h_ii)), MSE_(i) = (SSE - e_i^2/(1-h_ii)) / (n-p-1),
  against normal probability (Blom positions (i - 3/8)/(n + 1/4)) — the check of
  the paper's Fig. 17 (Design Expert's default residual plot).
"""
from __future__ import annotations

import os
from itertools import combinations

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from .doe import natural_to_coded  # noqa: E402

__all__ = ["studentized_residuals", "surface_plot", "normal_probability_plot", "all_plots", "horizon_figure"]


def studentized_residuals(model) -> np.ndarray:
    """Externally studentized residuals, shape (n,)."""
    e, h = model.residuals, model.leverage
    n, p = len(e), len(model.coef)
    sse = float(e @ e)
    mse_i = (sse - e ** 2 / (1 - h)) / (n - p - 1)
    return e / np.sqrt(mse_i * (1 - h))


def surface_plot(model, response: str, ranges: dict, path: str, hold: dict | str = "centre",
                 n: int = 41) -> str:
    """ranges: {factor: (low, high)} natural units in model factor order; hold: 'centre' or
    {factor: natural level} for factors not on the axes.  Writes a PNG and returns its path."""
    names = list(ranges)
    bounds = list(ranges.values())
    pairs = list(combinations(range(len(names)), 2))
    centre = np.array([(lo + hi) / 2 for lo, hi in bounds])
    level = centre.copy()
    if isinstance(hold, dict):
        for f, v in hold.items():
            level[names.index(f)] = v
    fig = plt.figure(figsize=(4.6 * len(pairs), 8.4))
    for col, (i, j) in enumerate(pairs):
        gi = np.linspace(*bounds[i], n)
        gj = np.linspace(*bounds[j], n)
        Gi, Gj = np.meshgrid(gi, gj)
        X = np.tile(level, (Gi.size, 1))
        X[:, i], X[:, j] = Gi.ravel(), Gj.ravel()
        Z = model.predict(natural_to_coded(X, bounds)).reshape(Gi.shape)
        others = ", ".join(f"{names[m]}={level[m]:g}" for m in range(len(names)) if m not in (i, j))
        ax = fig.add_subplot(2, len(pairs), col + 1, projection="3d")
        ax.plot_surface(Gi, Gj, Z, cmap="viridis", linewidth=0, antialiased=True)
        ax.set_xlabel(names[i]); ax.set_ylabel(names[j]); ax.set_zlabel(response)
        ax.set_title(f"{response}({names[i]}, {names[j]}), {others}", fontsize=9)
        ax2 = fig.add_subplot(2, len(pairs), len(pairs) + col + 1)
        cs = ax2.contourf(Gi, Gj, Z, levels=14, cmap="viridis")
        ax2.contour(Gi, Gj, Z, levels=14, colors="k", linewidths=0.4)
        fig.colorbar(cs, ax=ax2, label=response)
        ax2.set_xlabel(names[i]); ax2.set_ylabel(names[j])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def normal_probability_plot(models: dict, path: str) -> str:
    """models: {response: RSMModel}; one panel per response.  Returns the PNG path."""
    fig, axes = plt.subplots(1, len(models), figsize=(4.8 * len(models), 4.4), squeeze=False)
    for ax, (r, m) in zip(axes[0], models.items()):
        t = np.sort(studentized_residuals(m))
        k = len(t)
        pp = (np.arange(1, k + 1) - 0.375) / (k + 0.25)
        q = stats.norm.ppf(pp)
        ax.plot(t, q, "o", ms=5)
        sl, ic = np.polyfit(q, t, 1)
        ax.plot(sl * q + ic, q, "r-", lw=1)
        ticks = [1, 5, 10, 20, 30, 50, 70, 80, 90, 95, 99]
        ax.set_yticks(stats.norm.ppf(np.array(ticks) / 100), [str(v) for v in ticks])
        ax.set_xlabel("externally studentized residual")
        ax.set_ylabel("normal % probability")
        ax.set_title(f"{m.transform.label(r)}: normal plot of residuals", fontsize=10)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def all_plots(models: dict, ranges: dict, out_dir: str, hold: dict | str = "centre") -> list[str]:
    """Surface/contour PNG per response plus one residual normal-probability PNG."""
    os.makedirs(out_dir, exist_ok=True)
    paths = [surface_plot(m, r, ranges, os.path.join(out_dir, f"surface_{r}.png"), hold)
             for r, m in models.items()]
    paths.append(normal_probability_plot(models, os.path.join(out_dir, "residuals_normal.png")))
    return paths


def _h_ticks(ax, H) -> None:
    ax.set_xticks(H)
    ax.set_xticklabels([f"{h:g}" for h in H])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("window H (steps)")


def horizon_figure(horizons, rows, quantities, title: str, path: str) -> str:
    """Per-snapshot gradient mean +- sd against window length H for each ``(index, label)`` in
    ``quantities`` (rows: ``jaxdem.device.window.gradient_statistics`` dicts, one per H), and the
    objective's AD-vs-central-FD relative error per coordinate with the 10 % line. Returns path."""
    H = np.asarray(horizons, float)
    fig, axes = plt.subplots(1, len(quantities) + 1, figsize=(4.7 * (len(quantities) + 1), 4.2))
    for ax, (qi, label) in zip(axes, quantities):
        for j, (f, c) in enumerate(zip("ABC", ("C0", "C1", "C2"))):
            m = np.array([r["mean"][qi][j] for r in rows])
            sd = np.array([np.nan if r["sd"][qi][j] is None else r["sd"][qi][j] for r in rows])
            ax.errorbar(H * (1 + 0.03 * (j - 1)), m, yerr=sd, marker="o", color=c, capsize=3, label=f"x_{f}")
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1e-3)
        _h_ticks(ax, H)
        ax.set_title(label + "\nmean +- sd over snapshots", fontsize=9)
        ax.legend(fontsize=8)
    ax = axes[-1]
    errs = np.array([[r["gradcheck"]["rel_err"][j] if r.get("gradcheck") else np.nan for r in rows] for j in range(3)])
    if np.any(errs > 0):
        for j, (f, c) in enumerate(zip("ABC", ("C0", "C1", "C2"))):
            ax.plot(H, errs[j], marker="o", color=c, label=f"x_{f}")
        ax.axhline(0.1, color="k", ls="--", lw=0.8, label="10 %")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no finite-difference check", ha="center", transform=ax.transAxes)
    ax.set_xscale("log")
    _h_ticks(ax, H)
    ax.set_title("objective: |AD - FD| / max(|AD|, |FD|)", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
