"""A tuning session's bag (``log/``): one TuningEvaluation per logged evaluation and the
settings, rewritten from the log whenever a run of the session ends. No rclpy."""
from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np

from ehs_pso_tuner.session_log import LogEntry, read_log
from ehs_pso_tuner.session_settings import TuningSettings

EVALUATION_TOPIC = '/ehs/tuning/evaluation'  # in the session bag (log/) and on replay
EVALUATION_TYPE = 'ehs_interfaces/msg/TuningEvaluation'  # its type


def evaluation_cdr(e: LogEntry, settings: TuningSettings) -> tuple[int, bytes]:
    """One logged evaluation as a serialized TuningEvaluation, and its wall-clock stamp [ns]
    (the session bag's messages and the live view's)."""
    from ehs_episodes.bag_io import typestore

    ts = typestore()
    t = ts.types
    ns = int(e.ended_unix_s * 1e9)
    msg = t[EVALUATION_TYPE](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id=''),
        iteration=e.iteration, particle=e.particle, evaluation=e.evaluation,
        gains=np.array(e.gains), fitness=e.fitness, fitness_kind=settings.fitness,
        status=e.status, best_fitness=e.best_fitness,
        best_gains=np.array(e.best_gains or [math.nan] * 3),
        pbest_mode=settings.pso.pbest, bag=e.bag, wall_s=e.wall_s)
    return ns, bytes(ts.serialize_cdr(msg, EVALUATION_TYPE))


def write_session_bag(session: Path, settings: TuningSettings) -> Path:
    """(Re)write log/ from evaluations.jsonl: one TuningEvaluation per evaluation + settings."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from ehs_episodes.bag_io import typestore

    entries = read_log(session)
    out = session / 'log'
    # Written aside, then moved in whole; rosbags names the .mcap after its directory, so
    # the directory aside is called log too (its file stays log.mcap once moved).
    aside = session / '.log-writing'
    shutil.rmtree(aside, ignore_errors=True)
    aside.mkdir()
    tmp = aside / 'log'
    ts = typestore()
    t = ts.types
    writer = Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        c_eval = writer.add_connection(EVALUATION_TOPIC,
                                       EVALUATION_TYPE, typestore=ts)
        c_set = writer.add_connection('/ehs/tuning/settings', 'std_msgs/msg/String', typestore=ts)
        first = int((entries[0].ended_unix_s if entries else time.time()) * 1e9)
        writer.write(c_set, first, ts.serialize_cdr(t['std_msgs/msg/String'](
            data=json.dumps(settings.to_json())), 'std_msgs/msg/String'))
        for e in entries:
            ns, raw = evaluation_cdr(e, settings)
            writer.write(c_eval, ns, raw)
    finally:
        writer.close()
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    aside.rmdir()
    return out
