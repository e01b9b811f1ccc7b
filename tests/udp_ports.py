"""A loopback UDP port for the tests' own sockets."""
from __future__ import annotations

import socket


def kernel_udp_port() -> int:
    """A UDP port the kernel picked (an ephemeral one), free a moment ago: never one of the
    ROS domain's slice that ``free_udp_port`` goes round for the graphs."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])
