"""What identification reads from an episode: the command the valve was given and the three
readings it caused, sample by sample. No rclpy.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ehs_common.topics import VALVE_COMMAND
from ehs_episodes.bag_io import BagError, bag_topic, episode_options, read_episode
from ehs_episodes.episode import EpisodeData
from ehs_identification.errors import MissingData


class CommandSource(enum.Enum):
    """Where a recording's valve voltage comes from."""

    APPLIED = 'applied'      # the rig's own report of what drove the valve (Measurement)
    COMMANDED = 'commanded'  # the controller's command (a rig or bag without the report)


@dataclass(frozen=True)
class Recording:
    """One episode as the fit sees it: the readings and the command, on one sample grid."""

    name: str
    period_s: float
    force_n: np.ndarray
    p1_pa: np.ndarray
    p2_pa: np.ndarray
    voltage_v: np.ndarray  # the voltage held from each sample until the next [V]
    source: CommandSource = CommandSource.COMMANDED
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

    The voltage is the rig's own report of what drove the valve where the bag has it
    (:attr:`CommandSource.APPLIED`), else the recorded command. Readings the link dropped
    (jumps in the rig's own sample counter) come back as NaN rows on the rig's time grid, so
    that the fit keeps time; the drive over them is taken as the next reading's (the rig
    held its command: none can answer a reading that never came). Raises
    :class:`MissingData` if it has no valve command at all or fewer than 100 samples.
    """
    notes = list(data.notes)
    source = CommandSource.COMMANDED
    v = np.asarray(data.voltage_v, dtype=float)
    # The rig's report of the drive over (k-1, k] is the voltage held from k-1: where every
    # sample has it, it replaces the command (over a realtime link a late command is not
    # what the valve held), and the last sample, whose drive is not known yet, is dropped.
    applied = np.asarray(data.applied_v, dtype=float)[1:]
    if len(applied) >= 100 and np.isfinite(applied[:100]).all():
        v, source = applied, CommandSource.APPLIED
    elif len(v) == 0 or not np.isfinite(v).any():
        raise MissingData(f'{name} has no {bag_topic(VALVE_COMMAND)} messages: the fit needs '
                          'the command the valve was given')
    else:
        notes.append(f'{name}: the rig did not report the voltage it applied; fitted to the '
                     'recorded command (over a realtime link a late command is not what the '
                     'valve held)')
    m = len(v)
    readings = np.column_stack([data.force_n[:m], data.p1_pa[:m], data.p2_pa[:m]])
    ok = np.isfinite(v) & np.isfinite(readings).all(axis=1)
    n = m if ok.all() else int(np.argmin(ok))
    if n < m:
        notes.append(f'{name}: used the first {n} of {m} samples (the rest lack a reading '
                     'or a command)')
    if data.cut_short:
        notes.append(f'{name} was cut short: used the {n} complete samples it holds')
    if n < 100:
        raise MissingData(f'{name} has only {n} complete samples (the fit needs >= 100)')
    readings, v = readings[:n], v[:n]
    counter = np.asarray(data.rig_sample, dtype=float)[:n]
    if source is CommandSource.APPLIED and np.isfinite(counter).all():
        readings, v, dropped = _on_rig_grid(readings, v, counter)
        if dropped:
            notes.append(f'{name}: the link dropped {dropped} readings (the rig numbered '
                         f'{len(v)} samples): they are not scored, and the fit keeps time')
    return Recording(name, period_s, readings[:, 0].copy(), readings[:, 1].copy(),
                     readings[:, 2].copy(), v.copy(), source, tuple(notes))


def _on_rig_grid(readings: np.ndarray, volts: np.ndarray,
                 counter: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Readings and drive on the rig's own grid (NaN rows where a reading never came), and
    how many it lacks. ``volts[k]`` drives from reading k to the next one the rig made."""
    at = (counter - counter[0]).astype(np.int64)
    if np.any(np.diff(at) <= 0):  # not a counter the rig kept: leave the samples as they are
        return readings, volts, 0
    grid = np.full((at[-1] + 1, 3), np.nan)
    grid[at] = readings
    # volts[i] is the drive over the last rig period before reading i + 1; over the earlier
    # periods of a gap it is unknown, and the same one is the best guess (the rig held it).
    drive = volts[np.searchsorted(at, np.arange(at[-1] + 1), side='right') - 1]
    return grid, drive, int(at[-1] + 1 - len(at))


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
