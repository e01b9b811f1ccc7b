# Published by the plant when an episode ends (and when it starts).
uint8 RUNNING=0
uint8 COMPLETED=1
uint8 FAILED=2
std_msgs/Header header
uint8 status
uint64 samples         # measurement samples published in this episode
string reason          # why it failed, empty otherwise
