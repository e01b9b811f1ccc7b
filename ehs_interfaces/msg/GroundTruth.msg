# Noise-free plant states, published in simulation only.
std_msgs/Header header
uint64 sample
float64 xp_m                   # piston position [m]
float64 vp_m_per_s             # piston velocity [m/s]
float64 p1_pa                  # head-end pressure [Pa]
float64 p2_pa                  # rod-end pressure [Pa]
float64 x1_force_n             # F = ks*xp [N]
float64 x2_force_rate_n_per_s  # dF/dt = ks*vp [N/s]
float64 x3_net_force_n         # P1*A1 - P2*A2 [N]
float64 valve_voltage_v        # effective valve voltage after saturation and lag [V]
