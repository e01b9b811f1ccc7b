# One evaluation of a tuning session (an episode and its fitness), in the session bag.
std_msgs/Header header    # stamp: wall-clock time at which the evaluation ended
uint32 iteration          # PSO iteration, from 0
uint32 particle           # particle index, from 0
uint64 evaluation         # index of this evaluation in the session, from 0
float64[3] gains          # k1, k2, k3 evaluated
float64 fitness           # fitness of the episode (a penalty if status is not ok)
string fitness_kind       # itae [N s^2] | iae [N s] | ise [N^2 s] | itse [N^2 s^2]
string status             # ok | penalty: <reason>
float64 best_fitness      # lowest fitness of the session up to this evaluation
float64[3] best_gains     # the gains that gave it
string pbest_mode         # personal (standard PSO) | iteration (the paper's Pbest)
string bag                # episode bag, relative to the session directory ('' if none)
float64 wall_s            # wall time of the evaluation [s]
