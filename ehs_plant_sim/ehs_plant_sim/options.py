"""The options of the simulator node as a record: ROS parameters in the nodes,
plain values in the twin and in the parameter-file checks. No rclpy."""
from __future__ import annotations

from dataclasses import dataclass

from ehs_common.parameters import positive, setting

# lockstep: the simulator waits for each command (exact, reproducible); realtime: it runs on
# the wall clock as a rig does and holds the last command.
CLOCK_MODES = ('lockstep', 'realtime')


@dataclass(frozen=True)
class PlantNodeOptions:
    """How the node drives the simulation."""

    clock_mode: str = setting(CLOCK_MODES[0], ' | '.join(CLOCK_MODES))
    command_timeout_s: float = positive(2.0, 'lockstep: wall time to wait for a command [s]',
                                        3600.0, read_only=False)
    retransmit_s: float = positive(0.25, 'lockstep: resend the pending sample after [s]',
                                   3600.0, read_only=False)
    recorder_timeout_s: float = positive(
        10.0, 'lockstep: wall time to wait for a recorder that has fallen behind [s]', 3600.0,
        read_only=False)
    stale_periods: int = setting(5, 'realtime: periods before a held command becomes 0 V',
                                 1, 1_000_000, read_only=False)
    publish_ground_truth: bool = setting(True, 'publish noise-free states (simulation only)')

    def cross_checks(self) -> list[str]:
        """clock_mode must be known."""
        if self.clock_mode not in CLOCK_MODES:
            return [f'clock_mode must be one of {", ".join(CLOCK_MODES)}, got '
                    f'{self.clock_mode!r}']
        return []
