"""Write a twin episode into a bag with the same topics and types as the graph's recorder."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ehs_common import topics
from ehs_common.parameters import PlantParameters
from ehs_common.topics import sample_time_ns
from ehs_episodes.bag_io import EpisodeBagWriter, typestore
from ehs_episodes.episode import EpisodeData, EpisodeSpec


def write_twin_bag(data: EpisodeData, path: Path, spec: EpisodeSpec) -> None:
    """Serialize the twin's samples (rosbags CDR) into a rosbag2/MCAP directory."""
    ts = typestore()
    t: dict[str, Any] = ts.types  # rosbags types its message classes loosely
    Header, Time = t['std_msgs/msg/Header'], t['builtin_interfaces/msg/Time']
    writer = EpisodeBagWriter(path, episode=spec.as_dict())
    ks = PlantParameters().spring_stiffness_n_per_m
    nan = float('nan')  # the twin keeps no chamber pressures of the truth, nor the ESO's d
    h = Header(stamp=Time(sec=0, nanosec=0), frame_id='')
    try:
        for k in range(len(data.t_s)):
            ns = sample_time_ns(k, spec.period_s)
            h = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                       frame_id='')
            msgs = {
                topics.CLOCK: t['rosgraph_msgs/msg/Clock'](clock=h.stamp),
                topics.MEASUREMENT: t['ehs_interfaces/msg/Measurement'](
                    header=h, sample=k, force_n=data.force_n[k], p1_pa=data.p1_pa[k],
                    p2_pa=data.p2_pa[k], valve_applied_v=data.applied_v[k],
                    rig_sample=k),
                topics.STATE: t['ehs_interfaces/msg/State'](
                    header=h, sample=k, x1_force_n=data.x1_n[k],
                    x2_force_rate_n_per_s=data.x2_n_per_s[k], x3_net_force_n=data.x3_n[k],
                    estimated=False, valid=True, innovation_n=0.0, variance=np.zeros(3),
                    disturbance_n_per_s=nan),
                topics.REFERENCE: t['ehs_interfaces/msg/Reference'](
                    header=h, sample=k, force_n=data.reference_n[k], force_rate_n_per_s=0.0,
                    force_accel_n_per_s2=0.0, force_jerk_n_per_s3=0.0),
                topics.GROUND_TRUTH: t['ehs_interfaces/msg/GroundTruth'](
                    header=h, sample=k, xp_m=data.true_force_n[k] / ks,
                    vp_m_per_s=data.true_x2_n_per_s[k] / ks, p1_pa=nan, p2_pa=nan,
                    x1_force_n=data.true_force_n[k],
                    x2_force_rate_n_per_s=data.true_x2_n_per_s[k],
                    x3_net_force_n=data.true_x3_n[k], valve_voltage_v=data.voltage_v[k]),
                topics.VALVE_COMMAND: t['ehs_interfaces/msg/ValveCommand'](
                    header=h, sample=k, voltage_v=data.voltage_v[k], u_v=0.0, saturated=False,
                    safe_hold=False),
            }
            for name, msg in msgs.items():
                writer.write(name, ts.serialize_cdr(msg, topics.TOPIC_TYPES[name]), ns)
        # How it ended, as the rig's recorder stores it (the last status of the episode).
        failed = not data.end.ok
        status_t = t['ehs_interfaces/msg/EpisodeStatus']
        status = status_t(
            header=h, status=status_t.FAILED if failed else status_t.COMPLETED,
            samples=len(data.t_s),
            reason='; '.join(data.notes) if failed else '', end=int(data.end))
        writer.write(topics.EPISODE_STATUS, ts.serialize_cdr(
            status, topics.TOPIC_TYPES[topics.EPISODE_STATUS]), ns)
    finally:
        writer.close()
