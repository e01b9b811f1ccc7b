"""Excitation episodes that stay inside the safety limits, checked before they reach a rig.

An excitation is a closed-loop episode whose reference is a multisine, chirp or PRBS around an
operating point, under conservative gains and the sensors' own states (``measured``: the
Kalman observer assumes the model that identification is about to correct). Before it runs on
a rig it is checked twice: the reference itself against the limits (peak force and force
rate, with margins), and a rehearsal in the twin on the model the nodes hold (peak force,
pressures, force rate, and how often the command sits on the valve's limits). The rig's
supervisor still guards the real run. No rclpy.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ehs_common.parameters import ParameterError
from ehs_controller.backstepping import Gains
from ehs_controller.reference import EXCITATIONS, ReferenceSignal
from ehs_episodes.episode import EpisodeData, EpisodeSpec
from ehs_episodes.node_parameters import GraphRecords
from ehs_episodes.twin import run_twin
from ehs_episodes.twin_checks import TwinMargins, twin_hazards
from ehs_rig.safety import SafetyLimits

# The default excitation: 8 lines from 0.5 to 10 Hz, +/-300 N around the paper's 1000 N step,
# for 10 s (the identification benchmark's length), on the sensors' states with the force
# derivative low-passed at 50 Hz: without it the differentiated load-cell noise keeps the
# command on the valve's limits two samples in three (measured on the rig plant, any gains).
DEFAULT_EXCITATION = 'multisine:1000:300:0.5:10:8'
DEFAULT_DURATION_S = 10.0
DEFAULT_MODE = 'measured'
DEFAULT_CUTOFF_HZ = 50.0
CONSERVATIVE_GAINS = Gains(2000.0, 500.0, 100.0)


class UnsafeExcitation(ParameterError):
    """An excitation that would cross (or come too near) a safety limit; says which."""


@dataclass(frozen=True)
class Margins:
    """How close to each limit an excitation may come, as a share of the limit."""

    force: float = 0.8          # of safety.force_limit_n (reference and rehearsal)
    force_rate: float = 0.5     # of safety.force_rate_limit_n_per_s (the reference's peak)
    pressure: float = 0.9       # of each pressure limit (rehearsal)
    saturated: float = 0.2      # share of samples with the command on the valve's limit


def excitation_spec(reference: str = DEFAULT_EXCITATION, duration_s: float = DEFAULT_DURATION_S,
                    gains: Gains = CONSERVATIVE_GAINS, mode: str = DEFAULT_MODE,
                    period_s: float | None = None, seed: int = 0,
                    cutoff_hz: float = DEFAULT_CUTOFF_HZ) -> EpisodeSpec:
    """The episode of an excitation (raises ParameterError for a reference that does not
    excite: a step or a square is not an excitation)."""
    kind = ReferenceSignal.parse(reference).kind
    if kind not in EXCITATIONS:
        raise ParameterError(f'an excitation reference is one of {", ".join(EXCITATIONS)}, '
                             f'got {reference!r}')
    spec = EpisodeSpec(gains=gains, reference=reference, duration_s=duration_s, mode=mode,
                       seed=seed, derivative_cutoff_hz=cutoff_hz)
    return spec if period_s is None else dataclasses.replace(spec, period_s=period_s)


def check_reference(spec: EpisodeSpec, limits: SafetyLimits,
                    margins: Margins = Margins()) -> None:
    """The reference's own peak force and force rate against the limits (sampled at the
    episode's period); raises :class:`UnsafeExcitation`."""
    ref = ReferenceSignal.parse(spec.reference)
    t = np.arange(spec.samples) * spec.period_s
    values = np.array([ref.at(float(x))[:2] for x in t])
    peak, rate = float(np.max(np.abs(values[:, 0]))), float(np.max(np.abs(values[:, 1])))
    problems = []
    if peak > margins.force * limits.force_limit_n:
        problems.append(f'its peak force {peak:.0f} N is above {100 * margins.force:.0f} % of '
                        f'safety.force_limit_n ({limits.force_limit_n:g} N)')
    if rate > margins.force_rate * limits.force_rate_limit_n_per_s:
        problems.append(f'its peak force rate {rate:.0f} N/s is above '
                        f'{100 * margins.force_rate:.0f} % of safety.force_rate_limit_n_per_s '
                        f'({limits.force_rate_limit_n_per_s:g} N/s): lower the amplitude or '
                        'the top frequency')
    if problems:
        raise UnsafeExcitation(f'excitation {spec.reference}: ' + '; '.join(problems))


def rehearse(spec: EpisodeSpec, records: GraphRecords,
             margins: Margins = Margins()) -> EpisodeData:
    """Run the excitation in the twin on the nodes' model; raises :class:`UnsafeExcitation`
    if it faults there, comes near a limit, or chatters on the valve's limits."""
    data = run_twin(spec, records)
    problems = twin_hazards(data, records, TwinMargins(margins.force, margins.saturated,
                                                       margins.pressure))
    if problems:
        raise UnsafeExcitation(f'excitation {spec.reference}: ' + '; '.join(problems))
    return data
