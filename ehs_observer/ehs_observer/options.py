"""The observer node's options as a record (ROS parameters in the node, plain values in the
twin and in the parameter-file checks). No rclpy."""
from __future__ import annotations

from dataclasses import dataclass

from ehs_common.parameters import PERIOD_S, positive, setting
from ehs_observer.sources import MODES
from ehs_observer.state_step import COMMAND_INPUTS


@dataclass(frozen=True)
class ObserverOptions:
    """Observer settings; the Kalman design settings are a record of their own."""

    mode: str = setting(MODES[0], 'measured (sensors + differentiator) | kalman (force + '
                        'valve command) | eso (kalman with the lumped model error as a '
                        'fourth state, eso.*)', read_only=False)
    period_s: float = positive(PERIOD_S, 'sample period [s] (must match the plant)', 1.0)
    derivative_cutoff_hz: float = setting(
        0.0, 'low-pass corner on the force derivative [Hz], 0 = off', 0.0, 1e6, read_only=False)
    command_input: str = setting(COMMAND_INPUTS[0], 'kalman: valve command used for sample k: '
                                 'matched (that of k-1, waited for) | latest (the last '
                                 'heard) | applied (what the rig reports its valve held; '
                                 'realtime)',
                                 read_only=False)

    def cross_checks(self) -> list[str]:
        """Mode and command input known, cutoff below Nyquist."""
        out = []
        if self.command_input not in COMMAND_INPUTS:
            out.append(f'command_input must be one of {", ".join(COMMAND_INPUTS)}, got '
                       f'{self.command_input!r}')
        if self.mode not in MODES:
            out.append(f'mode must be one of {", ".join(MODES)}, got {self.mode!r}')
        if self.derivative_cutoff_hz >= 0.5 / self.period_s:
            out.append(f'derivative_cutoff_hz must be below Nyquist ({0.5 / self.period_s:g} Hz)')
        return out
