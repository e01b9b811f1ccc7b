"""In-process helpers for tests of the rig nodes (simulator, bridge): a probe that watches the
rig's measurements and episode status and, if asked, answers every sample with a command."""
from __future__ import annotations

import time
from collections.abc import Callable

import rclpy
from ehs_interfaces.msg import EpisodeStatus, Measurement, ValveCommand
from rclpy.executors import SingleThreadedExecutor

from ehs_common import topics
from ehs_common.ros_shell import LATCHED_QOS, LOOP_QOS


class ManualClock:
    """A monotonic clock that only moves when the test says so [s]; ``ns()`` in ns."""

    def __init__(self, t_s: float = 100.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s

    def ns(self) -> int:
        """The time in integer nanoseconds (for the UDP link's stamps)."""
        return round(self.t_s * 1e9)

    def advance(self, dt_s: float) -> None:
        """Move the clock on by ``dt_s``."""
        self.t_s += dt_s


def spin_until(executor, cond: Callable[[], bool], timeout_s: float = 10.0) -> None:
    """Spin ``executor`` until ``cond()`` holds; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    assert cond(), 'timed out'


def rig_probe(context, rig, namespace: str = '', answer_v: float | None = None):
    """A probe node beside ``rig`` in one executor, both links matched.

    Returns (probe node, executor, measurements, statuses, command publisher); with
    ``answer_v`` the probe answers each measurement with that valve voltage [V].
    """
    probe = rclpy.create_node('probe', namespace=namespace or '/', context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(rig)
    ex.add_node(probe)
    got: list[Measurement] = []
    status: list[EpisodeStatus] = []
    pub = probe.create_publisher(ValveCommand, topics.VALVE_COMMAND, LOOP_QOS)

    def on_measurement(m: Measurement) -> None:
        got.append(m)
        if answer_v is not None:
            pub.publish(ValveCommand(sample=m.sample, voltage_v=answer_v))
    probe.create_subscription(Measurement, topics.MEASUREMENT, on_measurement, LOOP_QOS)
    probe.create_subscription(EpisodeStatus, topics.EPISODE_STATUS, status.append, LATCHED_QOS)
    spin_until(ex, lambda: rig._pub_meas.get_subscription_count() >= 1
               and pub.get_subscription_count() >= 1)
    return probe, ex, got, status, pub
