"""What one episode is (its options) and what it produced (sampled arrays), without ROS."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehs_common import topics
from ehs_common.metrics import EpisodeMetrics, episode_metrics
from ehs_common.outcomes import EpisodeEnd
from ehs_common.parameters import PERIOD_S, ParameterError, SimulationSettings
from ehs_controller.backstepping import Gains
from ehs_controller.options import ControllerOptions
from ehs_controller.reference import DEFAULT_REFERENCE, ReferenceSignal
from ehs_observer.options import ObserverOptions
from ehs_observer.sources import MODES

DEFAULT_CUTOFF_HZ = ObserverOptions().derivative_cutoff_hz  # the observer node's default


@dataclass(frozen=True)
class EpisodeSpec:
    """The options of one episode (``./ehs episode`` flags)."""

    gains: Gains = field(default_factory=Gains)
    reference: str = DEFAULT_REFERENCE
    duration_s: float = 2.0
    period_s: float = PERIOD_S
    noise: bool = True
    seed: int = 0
    mode: str = MODES[0]
    derivative_cutoff_hz: float = DEFAULT_CUTOFF_HZ
    # The law cancels the observer's lumped-error estimate (mode eso; nothing to cancel in
    # the others): the controller's compensate_disturbance.
    compensate_disturbance: bool = ControllerOptions().compensate_disturbance

    def __post_init__(self) -> None:
        ReferenceSignal.parse(self.reference)
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ParameterError(f'duration must be > 0 s, got {self.duration_s}')
        if not (math.isfinite(self.period_s) and 0 < self.period_s <= 0.1):
            raise ParameterError(f'period must be in (0, 0.1] s, got {self.period_s}')
        if self.duration_s / self.period_s > 1e7:
            raise ParameterError('more than 1e7 samples: use a longer period or a shorter episode')
        if self.mode not in MODES:
            raise ParameterError(f'mode must be one of {", ".join(MODES)}, got {self.mode!r}')
        if self.seed < 0:
            raise ParameterError(f'seed must be >= 0, got {self.seed}')

    def node_parameters(self, plant_node: str = topics.PLANT_NODE) -> dict[str, dict[str, Any]]:
        """The nodes' ROS parameters that carry this episode's options, by node name (all
        but the period, which is fixed when the graph starts): the one mapping from an episode
        to the graph, used for the nodes' start-up file and to reconfigure them between
        episodes."""
        g = self.gains
        return {
            topics.CONTROLLER_NODE: {'k1': float(g.k1), 'k2': float(g.k2), 'k3': float(g.k3),
                                     'reference': self.reference,
                                     'compensate_disturbance': self.compensate_disturbance},
            topics.OBSERVER_NODE: {'mode': self.mode,
                                   'derivative_cutoff_hz': float(self.derivative_cutoff_hz)},
            plant_node: {'noise': self.noise, 'seed': int(self.seed)},
        }

    def as_dict(self) -> dict[str, Any]:
        """The options as JSON-able values (stored in each episode's bag)."""
        d = dataclasses.asdict(self)
        d['gains'] = [self.gains.k1, self.gains.k2, self.gains.k3]
        return d

    @property
    def samples(self) -> int:
        """Samples in the episode, t = 0 ... duration inclusive."""
        return int(round(self.duration_s / self.period_s)) + 1

    def simulation(self, base: SimulationSettings | None = None) -> SimulationSettings:
        """Simulation settings with this episode's period, noise and seed."""
        return dataclasses.replace(base or SimulationSettings(), period_s=self.period_s,
                                   noise=self.noise, seed=self.seed)


@dataclass
class EpisodeData:
    """Per-sample arrays of one episode, aligned by sample index (length = samples)."""

    t_s: np.ndarray
    force_n: np.ndarray          # measured (noisy) force
    p1_pa: np.ndarray
    p2_pa: np.ndarray
    x1_n: np.ndarray             # state handed to the controller
    x2_n_per_s: np.ndarray
    x3_n: np.ndarray
    reference_n: np.ndarray
    voltage_v: np.ndarray
    true_force_n: np.ndarray     # noise-free (NaN where no ground truth was recorded)
    true_x2_n_per_s: np.ndarray
    true_x3_n: np.ndarray
    # The voltage the valve was driven with over the period that ended at sample k, as the
    # rig reported it [V] (NaN: not reported, e.g. a bag older than the field).
    applied_v: np.ndarray
    rig_sample: np.ndarray       # the rig's own sample counter (NaN: not reported)
    notes: list[str] = field(default_factory=list)
    end: EpisodeEnd = EpisodeEnd.COMPLETED  # why it ended (a failed one ends early)
    cut_short: bool = False  # read from a bag whose writer died: what it held before

    COLUMNS = ('t_s', 'force_n', 'p1_pa', 'p2_pa', 'x1_n', 'x2_n_per_s', 'x3_n', 'reference_n',
               'voltage_v', 'true_force_n', 'true_x2_n_per_s', 'true_x3_n', 'applied_v',
               'rig_sample')

    @classmethod
    def empty(cls, n: int) -> EpisodeData:
        """Arrays of NaN to be filled sample by sample."""
        arrays: dict[str, Any] = {c: np.full(n, np.nan) for c in cls.COLUMNS}
        return cls(**arrays)

    def head(self, n: int) -> EpisodeData:
        """The first ``n`` samples."""
        return EpisodeData(**{c: getattr(self, c)[:n] for c in self.COLUMNS},
                           notes=list(self.notes), end=self.end, cut_short=self.cut_short)

    def estimation_rms(self, after_s: float = 0.0) -> tuple[float, float]:
        """RMS of x2 - true x2 [N/s] and x3 - true x3 [N] from ``after_s`` on (NaN if no truth)."""
        keep = self.t_s >= after_s
        e2 = self.x2_n_per_s[keep] - self.true_x2_n_per_s[keep]
        e3 = self.x3_n[keep] - self.true_x3_n[keep]
        return (float(np.sqrt(np.mean(e2 * e2))), float(np.sqrt(np.mean(e3 * e3))))

    def metrics(self) -> EpisodeMetrics:
        """Performance figures against the reference, on the measured force (as on the rig)."""
        return episode_metrics(self.t_s, self.force_n, self.reference_n)

    def __len__(self) -> int:
        return len(self.t_s)

