"""Topic and service names of the graph and its time base: one place for every node.

All names are relative, so a whole graph runs under a namespace (``--ros-args -r __ns:=/rig1``)
beside another one. Bags store the names as below with a leading slash, without the namespace.
"""
from __future__ import annotations

MEASUREMENT = 'ehs/measurement'
STATE = 'ehs/state'
REFERENCE = 'ehs/reference'
VALVE_COMMAND = 'ehs/valve_command'
GROUND_TRUTH = 'ehs/ground_truth'
EPISODE_STATUS = 'ehs/episode_status'
CLOCK = 'clock'
DIAGNOSTICS = 'diagnostics'

PLANT_RESET = 'ehs/plant/reset'
PLANT_START = 'ehs/plant/start_episode'
PLANT_CLEAR_FAULT = 'ehs/plant/clear_fault'   # std_srvs/Trigger: unlatch a safety fault
PLANT_ABORT = 'ehs/plant/abort'               # std_srvs/Trigger: end the episode, 0 V now
PLANT_STOP = 'ehs/plant/stop'                 # std_srvs/Trigger: end it as completed, 0 V
OBSERVER_RESET = 'ehs/observer/reset'
CONTROLLER_RESET = 'ehs/controller/reset'
RECORDER_START = 'ehs/recorder/start'
RECORDER_STOP = 'ehs/recorder/stop'
RECORDER_PROGRESS = 'ehs/recorder/progress'  # RecorderProgress: samples written so far

# Node names (the controller's parameters live at <ns>/controller).
PLANT_NODE = 'plant_sim'
BRIDGE_NODE = 'rig_bridge'   # the hardware bridge: same topics and services as plant_sim
OBSERVER_NODE = 'observer'
CONTROLLER_NODE = 'controller'
RECORDER_NODE = 'recorder'

# Topics with one message per sample: an episode of N samples has N of each.
PER_SAMPLE_TOPICS = (MEASUREMENT, STATE, REFERENCE, VALVE_COMMAND, GROUND_TRUTH)

# The loop topics' history (KEEP_LAST) [messages]: a reader this far behind a reliable writer
# loses samples. So a lockstep simulator that is recorded runs at most RECORDER_LEAD_SAMPLES
# ahead of the recorder's progress, which the recorder reports every RECORDER_PROGRESS_EVERY
# samples (lead + every < depth, with room for what is in flight).
LOOP_HISTORY_DEPTH = 500
RECORDER_LEAD_SAMPLES = LOOP_HISTORY_DEPTH // 2
RECORDER_PROGRESS_EVERY = LOOP_HISTORY_DEPTH // 10

# Topic -> ROS type, for the recorder and the bag readers.
TOPIC_TYPES = {
    MEASUREMENT: 'ehs_interfaces/msg/Measurement',
    STATE: 'ehs_interfaces/msg/State',
    REFERENCE: 'ehs_interfaces/msg/Reference',
    VALVE_COMMAND: 'ehs_interfaces/msg/ValveCommand',
    GROUND_TRUTH: 'ehs_interfaces/msg/GroundTruth',
    EPISODE_STATUS: 'ehs_interfaces/msg/EpisodeStatus',
    CLOCK: 'rosgraph_msgs/msg/Clock',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
}


def sample_time_ns(sample: int, period_s: float) -> int:
    """Simulated time of sample k [ns]; the plant stamps with it and the twin uses it too."""
    return round(sample * period_s * 1e9)
