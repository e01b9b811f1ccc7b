# Valve voltage: controller -> plant (and observer).
std_msgs/Header header
uint64 sample          # the measurement sample this command answers
float64 voltage_v      # valve command Vin [V], already limited to the valve range
float64 u_v            # model input u of eq 11 [V] (u = Vin extending, gamma*Vin retracting)
bool saturated         # the law asked for more than the voltage limit
bool safe_hold         # 0 V commanded because an input was bad or missing
