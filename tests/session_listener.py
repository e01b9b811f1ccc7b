"""Replay a tuning session into a listener node and return what it heard, in order."""
from __future__ import annotations

import time
from pathlib import Path

import rclpy
from ehs_interfaces.msg import Measurement, TuningEvaluation
from rclpy.qos import QoSProfile, ReliabilityPolicy

from ehs_app.replay import play_session
from ehs_common.ros_shell import SpinThread


def replay_session(session: Path, namespace: str, expected_messages: int,
                   timeout_s: float = 60.0) -> tuple[int, list[tuple[int, int]],
                                                     list[list[float]]]:
    """Play ``session`` (measurements only, 20x) to a listener under ``namespace``.

    Waits until ``expected_messages`` (evaluations + measurements) have come, or
    ``timeout_s``. Returns (episodes played, (iteration, particle) of each TuningEvaluation
    heard, the measured forces of each episode heard, split where the sample index is 0).
    """
    node = rclpy.create_node('session_listener', namespace=namespace)
    evaluations: list[tuple[int, int]] = []
    episodes: list[list[float]] = []

    def on_measurement(m: Measurement) -> None:
        if m.sample == 0:
            episodes.append([])
        episodes[-1].append(m.force_n)
    reliable = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(TuningEvaluation, 'ehs/tuning/evaluation',
                             lambda m: evaluations.append((m.iteration, m.particle)), reliable)
    node.create_subscription(Measurement, 'ehs/measurement', on_measurement, reliable)
    def heard() -> int:
        return len(evaluations) + sum(map(len, episodes))
    spinner = SpinThread(node)
    try:
        played = play_session(session, rate=20.0, topics=['/ehs/measurement'],
                              namespace=namespace, log=lambda _m: None, wait_s=timeout_s)
        deadline = time.monotonic() + timeout_s
        while heard() < expected_messages and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        spinner.stop()
        node.destroy_node()
    return played, evaluations, episodes
