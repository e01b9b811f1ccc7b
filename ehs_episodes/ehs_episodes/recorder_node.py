"""ROS node that records the loop's topics into episode bags (rosbag2, MCAP storage).

Subscribes to every topic of :data:`ehs_common.topics.TOPIC_TYPES` in serialized form and
writes the bytes as they come, stamped with the message's own header (simulated time).
``ehs/recorder/start`` opens a bag, ``ehs/recorder/stop`` closes it once every per-sample topic
has the expected count (or at once with ``force``), reporting the counts. While a bag is open,
``ehs/recorder/progress`` says every few samples how far the slowest recorded topic has got: a
lockstep simulator paces itself on it (:data:`ehs_common.topics.RECORDER_LEAD_SAMPLES`).
"""
from __future__ import annotations

import json
import sys
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ehs_interfaces.msg import (
    EpisodeStatus,
    GroundTruth,
    Measurement,
    RecorderProgress,
    Reference,
    State,
    ValveCommand,
)
from ehs_interfaces.srv import StartRecording, StopRecording
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ehs_common import topics
from ehs_common.ros_shell import (
    DIAGNOSTICS_QOS,
    LATCHED_QOS,
    LOOP_QOS,
    PROGRESS_QOS,
    Diagnostics,
    RecordParameters,
    run_nodes,
    unmatched_links,
)
from ehs_episodes.bag_io import BagError, EpisodeBagWriter, RecorderOptions

_TYPES = {topics.MEASUREMENT: Measurement, topics.STATE: State, topics.REFERENCE: Reference,
          topics.VALVE_COMMAND: ValveCommand, topics.GROUND_TRUTH: GroundTruth,
          topics.EPISODE_STATUS: EpisodeStatus, topics.CLOCK: Clock,
          topics.DIAGNOSTICS: DiagnosticArray}


class RecorderNode(Node):
    """Writes what it hears into the bag that is open, if any."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(topics.RECORDER_NODE, **kwargs)
        self._bag: EpisodeBagWriter | None = None
        self._opts = RecordParameters(self, RecorderOptions())
        self._required: tuple[str, ...] = topics.PER_SAMPLE_TOPICS
        self.bags_written = 0
        self._progress = RecorderProgress()
        self._pub_progress = self.create_publisher(RecorderProgress, topics.RECORDER_PROGRESS,
                                                   PROGRESS_QOS)
        self._subs = {}
        for name, msgtype in _TYPES.items():
            qos = LATCHED_QOS if name == topics.EPISODE_STATUS else (
                DIAGNOSTICS_QOS if name == topics.DIAGNOSTICS else LOOP_QOS)
            self._subs[name] = self.create_subscription(msgtype, name, self._writer_for(name),
                                                        qos, raw=True)
        self.create_service(StartRecording, topics.RECORDER_START, self._on_start)
        self.create_service(StopRecording, topics.RECORDER_STOP, self._on_stop)
        self._diag = Diagnostics(self, lambda: {
            'recording': self._bag is not None, 'bags_written': self.bags_written,
            'bag': str(self._bag.path) if self._bag else ''})

    def _writer_for(self, name: str):  # noqa: ANN202 (returns a callback)
        paced = name in topics.PER_SAMPLE_TOPICS or name == topics.CLOCK

        def write(data: bytes) -> None:
            if self._bag is not None:
                self._bag.write(name, data)
                if paced:
                    self._report_progress(self._bag)
        return write

    def _report_progress(self, bag: EpisodeBagWriter) -> None:
        """Publish the slowest recorded loop topic's count each time it has grown by
        RECORDER_PROGRESS_EVERY."""
        counts = bag.counts
        done = min(counts[topics.CLOCK], *(counts[t] for t in self._required))
        if done >= self._progress.samples + topics.RECORDER_PROGRESS_EVERY:
            self._progress.samples = done
            self._pub_progress.publish(self._progress)

    def _on_start(self, req: StartRecording.Request,
                  res: StartRecording.Response) -> StartRecording.Response:
        if self._bag is not None:
            res.success, res.message = False, f'already recording into {self._bag.path}'
            return res
        if not req.bag_path:
            res.success, res.message = False, 'bag_path is empty'
            return res
        required = tuple(t for t in topics.PER_SAMPLE_TOPICS
                         if req.ground_truth or t != topics.GROUND_TRUTH)
        waiting = unmatched_links({}, {self._subs[t]: 1 for t in (*required, topics.CLOCK)})
        if waiting:
            res.success, res.not_ready, res.message = False, True, waiting
            return res
        try:
            episode = json.loads(req.episode_json) if req.episode_json else None
            self._bag = EpisodeBagWriter(req.bag_path, self.get_namespace(), episode,
                                         self._opts.value.chunk_size_bytes)
        except (BagError, OSError, ValueError) as exc:
            res.success, res.message = False, str(exc)
            self._diag.set(DiagnosticStatus.ERROR, str(exc))
            return res
        self._required = required
        self._progress.samples = 0
        res.success, res.message = True, f'recording into {req.bag_path}'
        return res

    def _on_stop(self, req: StopRecording.Request,
                 res: StopRecording.Response) -> StopRecording.Response:
        bag = self._bag
        if bag is None:
            res.success, res.message = False, 'not recording'
            return res
        res.topics = list(bag.counts)
        res.counts = list(bag.counts.values())
        short = {t: c for t, c in bag.counts.items()
                 if t in self._required and c < req.expected_samples}
        res.complete = not short
        if short and not req.force:
            res.success = False
            res.message = 'waiting for ' + ', '.join(f'{t} ({c}/{req.expected_samples})'
                                                     for t, c in short.items())
            return res
        bag.close()
        self._bag = None
        self.bags_written += 1
        res.success = True
        res.message = f'closed {bag.path}' + ('' if res.complete else ' (incomplete)')
        return res


def main(args: list[str] | None = None) -> None:
    """Entry point: ``ros2 run ehs_pso_tuner recorder``."""
    sys.exit(run_nodes([RecorderNode], args))
