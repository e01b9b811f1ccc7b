"""The options of the hardware bridge as a record: ROS parameters in the node, plain values in
the parameter-file checks. No rclpy."""
from __future__ import annotations

from dataclasses import dataclass

from ehs_common.parameters import ParameterError, positive, setting
from ehs_rig import rig_protocol as rp
from ehs_rig.rig_protocol import BRIDGE_ADDRESS, DEVICE_ADDRESS


def parse_endpoint(text: str, what: str) -> tuple[str, int]:
    """``HOST:PORT`` as (host, port); ParameterError naming ``what`` otherwise."""
    host, _, port = text.rpartition(':')
    if not host or not port.isdigit():
        raise ParameterError(f'{what} must be HOST:PORT, got {text!r}')
    return host, int(port)


@dataclass(frozen=True)
class BridgeOptions:
    """Where the device is, how packets are authenticated, and what is stale."""

    clock_mode: str = setting('realtime', 'realtime only: a rig cannot wait for the graph')
    bind_host: str = setting(BRIDGE_ADDRESS[0], 'IPv4 address the bridge binds to: the '
                             'interface facing the rig (the wildcard 0.0.0.0 is refused)')
    bind_port: int = setting(BRIDGE_ADDRESS[1], 'UDP port the bridge binds to', 1, 65535)
    device_host: str = setting(DEVICE_ADDRESS[0], 'IPv4 address of the rig I/O box; packets '
                               'from any other address are dropped')
    device_port: int = setting(DEVICE_ADDRESS[1], 'UDP port of the rig I/O box', 1, 65535)
    key_file: str = setting('', 'file holding the shared HMAC-SHA256 key (>= 16 bytes, '
                            'chmod 600); required')
    max_age_periods: float = positive(1.0, 'a measurement older than this (by the device '
                                      'clock, offset-corrected) is stale and dropped [periods]',
                                      1000.0)
    device_silent_s: float = positive(0.5, 'reset refused when the device was not heard for '
                                      'this long [s]', 60.0)
    heartbeat_s: float = positive(0.01, 'between episodes, send 0 V this often [s]', 1.0)
    reset_retry_s: float = positive(0.05, 'send an unacknowledged RESET again this often '
                                    '(the same request: obeyed once) [s]', 10.0)
    reset_timeout_s: float = positive(2.0, 'stop resending a RESET after this long; a start '
                                      'is then refused, naming it [s]', 600.0)

    def cross_checks(self) -> list[str]:
        """Realtime only, explicit addresses, and a key file."""
        out = []
        if self.clock_mode != 'realtime':
            out.append(f"clock_mode must be 'realtime' for a bridge, got {self.clock_mode!r}")
        for what, host, port in (('bind', self.bind_host, self.bind_port),
                                 ('device', self.device_host, self.device_port)):
            try:
                rp.check_endpoint(host, port, what)
            except rp.ProtocolError as exc:
                out.append(str(exc))
        if not self.key_file:
            out.append('key_file is required: every packet is authenticated')
        return out
