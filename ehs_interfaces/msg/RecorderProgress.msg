# The recorder's progress through the bag it has open (ehs/recorder/progress), published every
# few samples. A lockstep simulator publishes no sample more than a set lead ahead of it: the
# loop topics' reliable writers keep a bounded history, and a recorder that fell further behind
# than that history would lose samples.
uint64 samples   # messages written of the recorded per-sample topic that has the fewest
