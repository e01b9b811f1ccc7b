# Sensor sample of the rig: plant (or hardware bridge) -> observer.
# header.stamp is the sample time (simulated time in lockstep mode).
std_msgs/Header header
uint64 sample          # sample index k since the last plant reset
float64 force_n        # load-cell force [N]
float64 p1_pa          # head-end chamber pressure [Pa]
float64 p2_pa          # rod-end chamber pressure [Pa]
float64 valve_applied_v  # voltage the valve was driven with over the period that ended at
                         # this reading, as the rig reports it [V]; NaN: the rig cannot tell
uint64 rig_sample        # the rig's own sample counter (a simulated plant: = sample); a
                         # jump of more than 1 is a reading the link dropped
