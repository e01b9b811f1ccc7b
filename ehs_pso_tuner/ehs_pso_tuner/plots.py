"""Figures of an episode (matplotlib, headless)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .episode import EpisodeData


def plot_episode(data: EpisodeData, path: Path, title: str) -> Path:
    """Force against reference, force rate, and valve voltage over time; saved as a PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True, constrained_layout=True)
    t = data.t_s
    ax = axes[0]
    ax.plot(t, data.reference_n, 'k--', lw=1.2, label='reference r')
    ax.plot(t, data.force_n, lw=0.8, alpha=0.8, label='measured force (load cell)')
    if not np.all(np.isnan(data.true_force_n)):
        ax.plot(t, data.true_force_n, lw=1.2, label='true force')
    ax.set_ylabel('force [N]')
    ax.legend(loc='lower right', fontsize=8)
    ax.grid(alpha=0.3)
    axes[1].plot(t, data.x2_n_per_s, lw=0.8, color='tab:purple')
    axes[1].set_ylabel('x2 = dF/dt [N/s]')
    axes[1].grid(alpha=0.3)
    axes[2].plot(t, data.voltage_v, lw=0.8, color='tab:red')
    axes[2].set_ylabel('valve command [V]')
    axes[2].set_xlabel('time since the step [s]')
    axes[2].grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
