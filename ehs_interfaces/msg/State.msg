# Backstepping state vector (eq 10): observer -> controller.
std_msgs/Header header
uint64 sample                  # sample index k this state belongs to
float64 x1_force_n             # x1 = F [N]
float64 x2_force_rate_n_per_s  # x2 = dF/dt [N/s]
float64 x3_net_force_n         # x3 = P1*A1 - P2*A2 [N]
bool estimated                 # false: from sensors (mode measured); true: observer estimate
bool valid                     # false: the input was bad or missing; the x fields are 0, act safely
float64 innovation_n           # y - C*x_hat before the update [N]; 0 when measured
float64[3] variance            # diagonal of the estimate covariance [N^2, (N/s)^2, N^2]; 0 when measured
float64 disturbance_n_per_s    # mode eso: the estimated lumped error of x3' [N/s] (the law cancels it); 0 otherwise
