"""A recorded lockstep episode never outruns its recorder: the recorder reports its progress,
and the simulator holds a sample while it is RECORDER_LEAD_SAMPLES ahead (in-process nodes).

Without it a recorder that a busy machine starves falls further behind than the loop topics'
history, and the reliable writers overwrite samples it has not taken (a confirmation of
``./ehs reproduce`` lost 70 of 2001 samples that way, scored on the first 1221)."""
from __future__ import annotations

import rclpy
from ehs_interfaces.msg import (
    EpisodeStatus,
    Measurement,
    RecorderProgress,
    Reference,
    State,
    ValveCommand,
)
from ehs_interfaces.srv import Reset, StartEpisode, StartRecording, StopRecording
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rig_probe import ManualClock, rig_probe, spin_until
from rosgraph_msgs.msg import Clock

from ehs_common import topics
from ehs_common.outcomes import EpisodeEnd
from ehs_common.ros_shell import LOOP_QOS, PROGRESS_QOS
from ehs_episodes.recorder_node import RecorderNode
from ehs_plant_sim.plant_node import PlantNode

LEAD = topics.RECORDER_LEAD_SAMPLES


def _fake_recorder(context, ex, namespace: str):
    """A node that matches the recorder's links on the plant and publishes its progress."""
    rec = rclpy.create_node('recorder', namespace=namespace, context=context)
    ex.add_node(rec)
    rec.create_subscription(Measurement, topics.MEASUREMENT, lambda _m: None, LOOP_QOS)
    rec.create_subscription(Clock, topics.CLOCK, lambda _m: None, LOOP_QOS)
    return rec, rec.create_publisher(RecorderProgress, topics.RECORDER_PROGRESS, PROGRESS_QOS)


def _start(plant: PlantNode, ex, samples: int) -> None:
    reset = Reset.Request(initial_force_n=0.0, expect_recorder=True)
    spin_until(ex, lambda: plant._on_reset(reset, Reset.Response()).success)
    period = plant._sim_params.value.period_s
    assert plant._on_start(StartEpisode.Request(duration_s=(samples - 1) * period),
                           StartEpisode.Response()).samples == samples


def test_the_plant_holds_a_sample_until_the_recorder_has_caught_up(context) -> None:
    clock = ManualClock()
    plant = PlantNode(context=context, namespace='/paced', clock=clock, parameter_overrides=[
        Parameter('noise', value=False), Parameter('publish_ground_truth', value=False)])
    probe, ex, got, status, _pub = rig_probe(context, plant, '/paced', answer_v=0.0)
    rec, progress = _fake_recorder(context, ex, '/paced')
    opts = plant._opts.value
    try:
        n = 2 * LEAD + 1
        _start(plant, ex, n)
        spin_until(ex, lambda: plant.counts['held_for_recorder'] == 1)
        assert [m.sample for m in got] == list(range(LEAD))  # and no further
        # Holding for the recorder is neither a silent controller nor a lost sample.
        clock.advance(opts.command_timeout_s + opts.retransmit_s)
        plant._watchdog()
        assert plant._running and plant.counts['retransmits'] == 0 and len(got) == LEAD
        progress.publish(RecorderProgress(samples=topics.RECORDER_PROGRESS_EVERY))
        spin_until(ex, lambda: plant.counts['held_for_recorder'] == 2)
        assert len(got) == LEAD + topics.RECORDER_PROGRESS_EVERY
        progress.publish(RecorderProgress(samples=n))
        spin_until(ex, lambda: any(s.status != EpisodeStatus.RUNNING for s in status))
        assert status[-1].status == EpisodeStatus.COMPLETED
        assert [m.sample for m in got] == list(range(n))
        # A recorder that stays behind ends the next episode as a watchdog's, 0 V held.
        got.clear()
        _start(plant, ex, n)
        spin_until(ex, lambda: plant.counts['held_for_recorder'] == 3)
        assert len(got) == LEAD  # the last episode's progress does not count for this one
        clock.advance(opts.recorder_timeout_s * 1.01)
        plant._watchdog()
        spin_until(ex, lambda: status[-1].status == EpisodeStatus.FAILED)
        assert status[-1].end == EpisodeEnd.WATCHDOG and plant._held_v == 0.0
    finally:
        for node in (plant, probe, rec):
            node.destroy_node()


def test_the_recorder_reports_the_slowest_recorded_topic(context, tmp_path) -> None:
    recorder = RecorderNode(context=context, namespace='/rec')
    probe = rclpy.create_node('probe', namespace='/rec', context=context)
    ex = SingleThreadedExecutor(context=context)
    for node in (recorder, probe):
        ex.add_node(node)
    types = {topics.MEASUREMENT: Measurement, topics.STATE: State,
             topics.REFERENCE: Reference, topics.VALVE_COMMAND: ValveCommand,
             topics.CLOCK: Clock}
    pubs = {t: probe.create_publisher(m, t, LOOP_QOS) for t, m in types.items()}
    heard: list[int] = []
    probe.create_subscription(RecorderProgress, topics.RECORDER_PROGRESS,
                              lambda m: heard.append(m.samples), PROGRESS_QOS)
    every = topics.RECORDER_PROGRESS_EVERY
    try:
        spin_until(ex, lambda: all(p.get_subscription_count() for p in pubs.values()))
        start = StartRecording.Request(bag_path=str(tmp_path / 'bag'), ground_truth=False)
        assert recorder._on_start(start, StartRecording.Response()).success
        spin_until(ex, lambda: recorder._pub_progress.get_subscription_count() == 1)

        def send(topic: str, k: int) -> None:
            pubs[topic].publish(types[topic]() if topic == topics.CLOCK
                                else types[topic](sample=k))
        for k in range(every + 10):
            for topic in types:
                if topic != topics.STATE or k < every - 1:
                    send(topic, k)
        spin_until(ex, lambda: recorder._bag.counts[topics.MEASUREMENT] == every + 10)
        spin_until(ex, lambda: recorder._bag.counts[topics.STATE] == every - 1)
        assert heard == []  # one topic is a sample short of the first report
        send(topics.STATE, every - 1)
        spin_until(ex, lambda: heard == [every])
        res = recorder._on_stop(StopRecording.Request(expected_samples=0, force=True),
                                StopRecording.Response())
        assert res.success
    finally:
        recorder.destroy_node()
        probe.destroy_node()
