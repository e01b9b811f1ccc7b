"""What identification reads from an episode: the command the valve was given and the three
readings it caused, sample by sample. No rclpy.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ehs_common.topics import VALVE_COMMAND
from ehs_episodes.bag_io import BagError, bag_topic, episode_options, read_episode
from ehs_episodes.episode import EpisodeData
from ehs_identification.errors import MissingData


@dataclass(frozen=True)
class Recording:
    """One episode as the fit sees it: the readings and the command, on one sample grid."""

    name: str
    period_s: float
    force_n: np.ndarray
    p1_pa: np.ndarray
    p2_pa: np.ndarray
    voltage_v: np.ndarray  # the command sent at each sample (held until the next)
    notes: tuple[str, ...] = field(default=())

    def __len__(self) -> int:
        return len(self.force_n)

    @property
    def duration_s(self) -> float:
        """Length of the recording [s]."""
        return len(self) * self.period_s

    def outputs(self) -> np.ndarray:
        """The readings as an (N, 3) array: force [N], P1 [Pa], P2 [Pa]."""
        return np.column_stack([self.force_n, self.p1_pa, self.p2_pa])


def from_episode(data: EpisodeData, period_s: float, name: str = 'episode') -> Recording:
    """The complete prefix of an episode: every sample that has a reading and a command.

    Raises :class:`MissingData` if it has no valve command at all or fewer than 100 samples.
    """
    notes = list(data.notes)
    v = np.asarray(data.voltage_v, dtype=float)
    if len(v) == 0 or not np.isfinite(v).any():
        raise MissingData(f'{name} has no {bag_topic(VALVE_COMMAND)} messages: the fit needs '
                          'the command the valve was given')
    ok = np.isfinite(v) & np.isfinite(data.force_n) & np.isfinite(data.p1_pa) \
        & np.isfinite(data.p2_pa)
    n = len(v) if ok.all() else int(np.argmin(ok))
    if n < len(v):
        notes.append(f'{name}: used the first {n} of {len(v)} samples (the rest lack a reading '
                     'or a command)')
    if data.cut_short:
        notes.append(f'{name} was cut short: used the {n} complete samples it holds')
    if n < 100:
        raise MissingData(f'{name} has only {n} complete samples (the fit needs >= 100)')
    return Recording(name, period_s, np.array(data.force_n[:n]), np.array(data.p1_pa[:n]),
                     np.array(data.p2_pa[:n]), v[:n].copy(), tuple(notes))


def load(path: str | Path) -> Recording:
    """A recording from an episode bag (raises :class:`MissingData` or BagError, one line)."""
    p = Path(path)
    try:
        data = read_episode(p)
    except BagError as exc:
        raise MissingData(str(exc)) from None
    options = episode_options(p) or {}
    period = float(options.get('period_s') or 0.0)
    if not period > 0:  # a bag without its options: the sample spacing of its stamps
        period = float(np.median(np.diff(data.t_s))) if len(data.t_s) > 1 else 0.0
    if not period > 0:
        raise MissingData(f'{p}: cannot tell its sample period')
    return from_episode(data, period, p.name)
