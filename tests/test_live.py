"""A live graph driven the ROS way: ``./ehs up`` brings it up and runs the loop continuously;
the CLI's verbs change a gain, record a bag on demand, stop and start the loop through the
rig's services and read the diagnostics; the Foxglove live view serves what the graph
publishes (a WebSocket client decodes it and finds the recorded messages); Ctrl-C stops the
loop with the valve at 0 V and every process with it."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from foxglove_ws import FoxgloveClient

from ehs_app import ros_tools
from ehs_app.cli import main
from ehs_app.live_view import LiveView

pytestmark = pytest.mark.graph

NS = '/live'
# What the Foxglove client subscribes to (channels are named as in the bags).
LIVE = ('/ehs/measurement', '/ehs/valve_command', '/ehs/reference', '/ehs/episode_status')


def _served_as_recorded(client: FoxgloveClient, bag: Path) -> None:
    """Every per-sample message the view served for a sample the bag holds is the bag's."""
    from rosbags.highlevel import AnyReader
    fields = {'/ehs/measurement': ('force_n', 'p1_pa', 'p2_pa', 'rig_sample'),
              '/ehs/valve_command': ('voltage_v', 'u_v', 'saturated', 'safe_hold'),
              '/ehs/reference': ('force_n', 'force_rate_n_per_s')}
    recorded: dict[str, dict[int, tuple]] = {t: {} for t in fields}
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages([c for c in reader.connections
                                              if c.topic in fields]):
            m = reader.deserialize(raw, conn.msgtype)
            recorded[conn.topic][m.sample] = tuple(getattr(m, f) for f in fields[conn.topic])
    for topic, names in fields.items():
        served = {m.sample: tuple(getattr(m, f) for f in names)
                  for _, m in list(client.messages[topic])}
        both = sorted(set(served) & set(recorded[topic]))
        assert len(both) > 100, (topic, len(served), len(recorded[topic]))
        wrong = [k for k in both if served[k] != recorded[topic][k]]
        assert not wrong, (topic, wrong[:3], served[wrong[0]], recorded[topic][wrong[0]])


def _rig(diag: ros_tools.DiagnosticsView, timeout_s: float = 60.0,
         **want: str) -> dict[str, str]:
    """The rig's diagnostics once they show ``want`` (key: value), or fail after timeout.

    One subscription for the whole test: a fresh one per look would spend its window on
    discovery, and on a loaded machine might hear nothing within it."""
    deadline = time.monotonic() + timeout_s
    values: dict[str, str] = {}
    while time.monotonic() < deadline:
        diag.refresh_topics()
        st = diag.latest.get(f'{NS}/plant_sim')
        if st is not None:
            values = {kv.key: kv.value for kv in st.values}
            if all(values.get(k) == v for k, v in want.items()):
                return values
        time.sleep(0.05)  # (a poll interval; the condition decides)
    raise AssertionError(f'the rig never showed {want}: {values}')


def test_up_record_set_stop_start_and_ctrl_c(ros, tmp_path: Path,
                                             capfd: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / 'rig.yaml'
    # Watchdogs of 2 s: each verb's node joining and leaving the graph can stall a DDS write
    # for ~333 ms, with the GIL held (docs/live.md); what is tested here is the workflow.
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'safety': {
        'command_timeout_periods': 1000, 'measurement_timeout_periods': 1000}}}}))
    up = subprocess.Popen(
        [sys.executable, '-m', 'ehs_app.cli', 'up', '--namespace', NS, '--clock', 'realtime',
         '--deployment', 'fused', '--period', '0.002', '--rt-priority', '20', '--params',
         str(params), '--mode', 'kalman', '--gains', '2681,500,100'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    diag = ros_tools.DiagnosticsView()
    try:
        first = int(_rig(diag, 120.0, running='True')['samples_published'])
        # A gain set the ROS way reaches the in-process controller of the fused loop.
        assert main(['param', 'set', f'{NS}/controller', 'k1', '3000']) == 0
        assert ros_tools.param_get(f'{NS}/controller', ['k1']) == {'k1': 3000.0}
        # Record on demand, from the graph's recorder, while the loop runs and the live view
        # serves it to a Foxglove client.
        live = LiveView(NS, port=0)
        client = FoxgloveClient(f'ws://127.0.0.1:{live.port}', list(LIVE))
        try:
            assert client.wait(lambda c: c.subscribed() == set(LIVE), 10.0), client.channels
            assert '/ehs/state' not in client.channels  # (not plotted: served on request)
            assert client.wait(lambda c: all(c.messages[t] for t in LIVE[:3]), 30.0)
            bag = tmp_path / 'live_bag'
            assert main(['record', '-o', str(bag), '--namespace', NS, '--duration', '1.5']) == 0
            assert 'closed' in capfd.readouterr().out
            from ehs_episodes.bag_info import bag_info
            info = bag_info(bag)
            counts = {t.name: t.count for t in info.topics}
            assert counts['/ehs/measurement'] > 100 and counts['/ehs/valve_command'] > 100, counts
            _served_as_recorded(client, bag)
            # Stop (the episode ends as completed, valve at 0 V), then start again, continuous.
            assert main(['service', 'call', f'{NS}/ehs/plant/stop']) == 0
            assert 'stopped after' in capfd.readouterr().out
            # (the latched status reaches the view's client too)
            assert client.wait(lambda c: any(
                m.status == 1 for _, m in c.messages['/ehs/episode_status']), 30.0)
        finally:
            client.close()
            live.close()
        stopped = int(_rig(diag, 30.0, running='False')['samples_published'])
        assert stopped > first
        assert main(['service', 'call', f'{NS}/ehs/plant/start_episode',
                     '{duration_s: 0}']) == 0
        assert 'continuous' in capfd.readouterr().out
        assert int(_rig(diag, 30.0, running='True')['samples_published']) >= stopped
        # A snapshot shows the nodes discovered by its end: on a loaded machine the loop's
        # process may be discovered after the recorder's, so ask again until it is.
        deadline = time.monotonic() + 60.0
        view = ''
        while not (f'{NS}/plant_sim' in view and f'{NS}/controller' in view):
            assert time.monotonic() < deadline, view
            assert main(['diagnostics', '--once', '--period', '1.5']) == 0
            view = capfd.readouterr().out
        assert 'k1: 3000.0' in view
    finally:
        diag.close()
        os.killpg(up.pid, signal.SIGINT)  # Ctrl-C
        out, _ = up.communicate(timeout=60)
        print(out)  # (shown when the test fails)
    assert up.returncode == 128 + signal.SIGINT, out
    assert 'running continuously' in out and 'episode completed' in out, out
    # Every node of the graph went with it.
    deadline = time.monotonic() + 30.0
    while any(n.startswith(f'{NS}/') for n in ros_tools.node_list(1.0)):
        assert time.monotonic() < deadline, ros_tools.node_list(1.0)
