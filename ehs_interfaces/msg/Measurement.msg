# Sensor sample of the rig: plant (or hardware bridge) -> observer.
# header.stamp is the sample time (simulated time in lockstep mode).
std_msgs/Header header
uint64 sample          # sample index k since the last plant reset
float64 force_n        # load-cell force [N]
float64 p1_pa          # head-end chamber pressure [Pa]
float64 p2_pa          # rod-end chamber pressure [Pa]
