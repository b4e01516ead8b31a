"""Figures in the style of the publications (PNG, written atomically)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def sample_evolution(result, truth: np.ndarray | None, labels, path: Path, title: str) -> Path:
    """Publication 2 Fig. 7: density of each state variable over the steps, with mean and ground truth."""
    d = result.mean.shape[1]
    fig, axes = plt.subplots(d, 1, sharex=True, figsize=(9, 2.2 * d), constrained_layout=True)
    axes = np.atleast_1d(axes)
    k = np.arange(len(result.t))
    for j, ax in enumerate(axes):
        if result.histograms is not None:
            e = 1e3 * result.hist_edges[j]
            H = result.histograms[:, j, :].T.astype(float)
            ax.imshow(np.log1p(H), origin="lower", aspect="auto", cmap="Greys",
                      extent=[k[0] - 0.5, k[-1] + 0.5, e[0], e[-1]] if len(k) else None)
        ax.plot(k, 1e3 * result.mean[:, j], color="tab:orange", lw=1.2, label="estimate (mean)")
        if truth is not None:
            ax.axhline(1e3 * truth[j], color="tab:green", ls="--", lw=1.0, label="ground truth")
        ax.set_ylabel(f"{labels[j]} [mm]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("step k")
    return _save(fig, path)


def error_boxplot(result: dict, path: Path) -> Path:
    """Publication 2 Fig. 8: final error per policy and N (simulated)."""
    runs = result["runs"]
    pols = list(result["reliability"])
    ns = sorted({r["n"] for r in runs})
    fig, ax = plt.subplots(figsize=(10, 4), constrained_layout=True)
    width = 0.8 / max(len(pols), 1)
    colors = {"diffusion": "tab:blue", "gaussian": "tab:orange", "bridge": "tab:green"}
    for i, pol in enumerate(pols):
        data = [[r["error_mm"] for r in runs if r["policy"] == pol and r["n"] == n] or [np.nan] for n in ns]
        pos = np.arange(len(ns)) + (i - (len(pols) - 1) / 2) * width
        bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, showfliers=True)
        for b in bp["boxes"]:
            b.set_facecolor(colors.get(pol, "grey"))
        ax.plot([], [], color=colors.get(pol, "grey"), lw=6, label=pol)
    ax.axhline(1.0, color="red", ls=":", lw=1)
    ax.set_xticks(np.arange(len(ns)), [str(n) for n in ns])
    ax.set_yscale("log")
    ax.set_xlabel("number of particles N")
    ax.set_ylabel("final error e [mm]")
    ax.set_title("Final estimation error (simulated; Publication 2 Fig. 8)")
    ax.legend()
    return _save(fig, path)


def reliability_plot(result: dict, path: Path) -> Path:
    """Publication 2 Fig. 9: share of runs with e < 1 mm per policy over N (simulated)."""
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for pol, rel in result["reliability"].items():
        ns = sorted(int(n) for n in rel)
        ax.plot(ns, [100 * rel[str(n)] for n in ns], marker="o", label=pol)
    ax.axhline(95, color="red", ls=":", lw=1, label="95 %")
    ax.set_xscale("log")
    ax.set_xlabel("number of particles N")
    ax.set_ylabel("reliability S [%]")
    ax.set_ylim(-5, 105)
    ax.set_title("Reliability (simulated; Publication 2 Fig. 9)")
    ax.legend()
    return _save(fig, path)
