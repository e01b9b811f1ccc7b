"""Offline re-estimation: an episode's force and valve command replayed into a fresh observer.

The observer runs as its own process (``ros2 run ehs_observer observer`` with the given
parameter overrides), the bag's ``/ehs/measurement`` and ``/ehs/valve_command`` are replayed
into it at the recorded pace, and its ``ehs/state`` answers are collected and compared with
the episode's ground truth (or, without one, with what the episode recorded).
"""
from __future__ import annotations

import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor

from ehs_app.replay import BagPlayer
from ehs_common import topics
from ehs_common.ros_shell import LOOP_QOS
from ehs_episodes.bag_io import BagError, read_episode
from ehs_episodes.episode import EpisodeData
from ehs_episodes.processes import executable, shared_params_file


@dataclass
class Reestimate:
    """The new estimates, sample by sample, and how they compare."""

    x1_n: np.ndarray
    x2_n_per_s: np.ndarray
    x3_n: np.ndarray
    rms_x2_new: float        # against the ground truth (or the recorded states) [N/s]
    rms_x3_new: float        # [N]
    rms_x2_recorded: float   # the episode's own estimate against the same reference [N/s]
    rms_x3_recorded: float
    against: str             # 'ground truth' | 'recorded states'


REQUEST_TIMEOUT_S = 3.0  # one reset request, before it is sent again [s]


def reestimate(bag: Path, overrides: list[str], *, namespace: str = '/reestimate',
               after_s: float = 0.0, timeout_s: float = 120.0) -> Reestimate:
    """Run it (rclpy must be initialised); ``overrides`` are ``name:=value`` parameters."""
    from ehs_interfaces.msg import State
    from ehs_interfaces.srv import Reset
    recorded = read_episode(bag)
    n = len(recorded)
    args = [executable('ehs_observer', 'observer'), '--ros-args', '--params-file',
            shared_params_file()]
    for o in overrides:
        args += ['-p', o]
    # Its output goes to a file, not a pipe nobody reads: DDS can print a lot at start-up
    # (one line per stale shared-memory segment) and a full pipe would block the node.
    log = tempfile.TemporaryFile()  # noqa: SIM115 (closed below)
    proc = subprocess.Popen([*args, '-r', f'__ns:={namespace}'], stdout=log,
                            stderr=subprocess.STDOUT)
    node = rclpy.create_node('reestimate_probe', namespace=namespace)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    got: dict[int, tuple[float, float, float]] = {}

    def on_state(m: Any) -> None:
        got.setdefault(m.sample, (m.x1_force_n, m.x2_force_rate_n_per_s, m.x3_net_force_n))

    node.create_subscription(State, topics.STATE, on_state, LOOP_QOS)
    reset = node.create_client(Reset, topics.OBSERVER_RESET)
    player = BagPlayer(bag, topics=['/' + topics.MEASUREMENT, '/' + topics.VALVE_COMMAND],
                       namespace=namespace)
    deadline = time.monotonic() + timeout_s
    try:
        _wait_reset(proc, log, reset, ex, deadline)
        # Play in a thread and take the answers meanwhile, so no history queue overflows.
        playing = threading.Thread(target=player.play, daemon=True,
                                   args=(max(deadline - time.monotonic(), 0.1),))
        playing.start()
        while (playing.is_alive() or len(got) < n) and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.01)
        playing.join(1.0)
        if len(got) < n:
            tail = _output(log)[-300:]
            raise BagError(f'the observer answered {len(got)} of {n} samples'
                           + (f'; its output ends: {tail}' if tail else ''))
    finally:
        player.destroy_node()
        node.destroy_node()
        proc.terminate()
        proc.wait(10)
        log.close()
    return _compared(recorded, np.array([got[k] for k in range(n)]), after_s)


def _output(log: Any) -> str:
    """What the observer process printed so far."""
    log.seek(0)
    return str(log.read().decode(errors='replace').strip())


def _wait_reset(proc: subprocess.Popen, log: Any, reset: Any, ex: SingleThreadedExecutor,
                deadline: float) -> None:
    """Until the observer's reset succeeds: it answers not_ready until its links (to us and
    to the player) are matched, the same handshake as before an episode."""
    from ehs_interfaces.srv import Reset
    last = 'its reset service never answered'
    while True:
        if proc.poll() is not None:
            raise BagError('the observer refused its settings: ' + _output(log)[-400:])
        if time.monotonic() > deadline:
            raise BagError(f'the observer never got ready: {last}')
        if reset.service_is_ready():
            # A request sent before the server has matched this client's writer is lost
            # (DDS discovery is per endpoint): give each one a few seconds, then ask again.
            future = reset.call_async(Reset.Request(initial_force_n=0.0))
            give_up = min(deadline, time.monotonic() + REQUEST_TIMEOUT_S)
            while not future.done() and time.monotonic() < give_up:
                ex.spin_once(timeout_sec=0.05)
            if future.done():
                if future.result().success:
                    return
                last = future.result().message
            else:
                reset.remove_pending_request(future)
                last = 'its reset service never answered (asked again and again)'
        ex.spin_once(timeout_sec=0.05)


def _compared(recorded: EpisodeData, x: np.ndarray, after_s: float) -> Reestimate:
    """The new estimates ``x`` (N, 3) and the recorded ones against the ground truth (or the
    recorded states, in a bag without it), from ``after_s`` on."""
    has_truth = not np.all(np.isnan(recorded.true_x2_n_per_s))
    ref2 = recorded.true_x2_n_per_s if has_truth else recorded.x2_n_per_s
    ref3 = recorded.true_x3_n if has_truth else recorded.x3_n
    keep = recorded.t_s >= after_s

    def rms(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.sqrt(np.mean((a[keep] - b[keep]) ** 2)))

    return Reestimate(x[:, 0], x[:, 1], x[:, 2], rms(x[:, 1], ref2), rms(x[:, 2], ref3),
                      rms(recorded.x2_n_per_s, ref2), rms(recorded.x3_n, ref3),
                      'ground truth' if has_truth else 'recorded states')
