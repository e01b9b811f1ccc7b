"""Figures of a fit: measured against simulated readings (matplotlib, headless)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ehs_identification.fit import CHANNELS, Prediction

_UNITS = {'force': ('force [N]', 1.0), 'p1': ('P1 [MPa]', 1e-6), 'p2': ('P2 [MPa]', 1e-6)}


def plot_fit(pred: Prediction, period_s: float, path: Path, title: str,
             window_s: float | None = None) -> Path:
    """Force and both pressures, measured and simulated, over time (all of it, or the first
    ``window_s`` seconds above a zoom of 0.2 s); saved as a PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    n = len(pred.measured)
    t = np.arange(n) * period_s
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), constrained_layout=True,
                             gridspec_kw={'width_ratios': [3, 1]})
    end = n if window_s is None else min(n, int(window_s / period_s))
    scored = np.flatnonzero(~np.isnan(pred.simulated[:, 0]))
    z0 = int(scored[len(scored) // 2]) if len(scored) else 0
    zoom = slice(z0, min(n, z0 + int(0.2 / period_s)))
    for j, name in enumerate(CHANNELS):
        label, scale = _UNITS[name]
        for ax, part in ((axes[j, 0], slice(0, end)), (axes[j, 1], zoom)):
            ax.plot(t[part], pred.measured[part, j] * scale, lw=0.6, alpha=0.7, label='measured')
            ax.plot(t[part], pred.simulated[part, j] * scale, lw=1.0, label='model')
            ax.grid(alpha=0.3)
        axes[j, 0].set_ylabel(label)
        axes[j, 0].set_title(f'{name}: NRMSE {100 * pred.nrmse[name]:.1f} %', fontsize=9,
                             loc='left')
    axes[0, 0].legend(loc='upper right', fontsize=8)
    axes[0, 1].set_title('zoom: 0.2 s', fontsize=9, loc='left')
    axes[-1, 0].set_xlabel('time [s]')
    axes[-1, 1].set_xlabel('time [s]')
    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
