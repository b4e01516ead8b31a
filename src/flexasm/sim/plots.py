"""Figures of simulated runs (ground truth; evaluation only)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_insertion(trace, summary, path: Path) -> Path:
    """Insertion depth (mm) and contact force (N) over time, written atomically as PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5), constrained_layout=True)
    ax1.plot(trace.t, trace.depth_mm, color="tab:blue")
    ax1.set_ylabel("depth of D below C [mm]")
    ax1.grid(alpha=0.3)
    ax1.set_title(f"{summary.scenario} (simulated): inserted={summary.inserted}, "
                  f"final error {summary.final_position_error_mm:.2f} mm / {summary.final_rotation_error_deg:.2f} deg")
    ax2.plot(trace.t, trace.contact_force_n, color="tab:red")
    ax2.set_ylabel("contact force [N]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path
