# Force set-point and the derivatives the control law needs (eq 12).
std_msgs/Header header
uint64 sample                     # sample index k
float64 force_n                   # r [N]
float64 force_rate_n_per_s        # dr/dt [N/s]
float64 force_accel_n_per_s2      # d2r/dt2 [N/s^2]
float64 force_jerk_n_per_s3       # d3r/dt3 [N/s^3]
