"""Figures of an episode (matplotlib, headless)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ehs_episodes.episode import EpisodeData


def plot_episode(data: EpisodeData, path: Path, title: str) -> Path:
    """Force against reference, force rate, and valve voltage over time; saved as a PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(8, 9.5), sharex=True, constrained_layout=True)
    t = data.t_s
    ax = axes[0]
    ax.plot(t, data.reference_n, 'k--', lw=1.2, label='reference r')
    ax.plot(t, data.force_n, lw=0.8, alpha=0.8, label='measured force (load cell)')
    if not np.all(np.isnan(data.true_force_n)):
        ax.plot(t, data.true_force_n, lw=1.2, label='true force')
    ax.set_ylabel('force [N]')
    ax.legend(loc='lower right', fontsize=8)
    ax.grid(alpha=0.3)
    has_truth = not np.all(np.isnan(data.true_x2_n_per_s))
    for ax, state, truth, label in ((axes[1], data.x2_n_per_s, data.true_x2_n_per_s,
                                     'x2 = dF/dt [N/s]'),
                                    (axes[2], data.x3_n, data.true_x3_n,
                                     'x3 = P1 A1 - P2 A2 [N]')):
        if has_truth:
            ax.plot(t, truth, lw=2.5, color='tab:green', alpha=0.45, label='true')
        ax.plot(t, state, lw=0.7, color='tab:purple', label='state given to the controller')
        if has_truth:
            ax.legend(loc='upper right', fontsize=8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[3].plot(t, data.voltage_v, lw=0.8, color='tab:red')
    axes[3].set_ylabel('valve command [V]')
    axes[3].set_xlabel('time since the episode start [s]')
    axes[3].grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
