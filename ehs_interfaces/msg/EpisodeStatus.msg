# Published by the plant when an episode ends (and when it starts).
uint8 RUNNING=0
uint8 COMPLETED=1
uint8 FAILED=2
# Why it ended (ehs_common.outcomes.EpisodeEnd has the same values).
uint8 END_COMPLETED=0      # ran its whole duration (or is still running)
uint8 END_STROKE=1         # the piston left its stroke
uint8 END_SAFETY_LIMIT=2   # force, a pressure, the force rate or the command beyond its limit
uint8 END_SAFE_HOLD=3      # the controller held 0 V: its state was invalid
uint8 END_WATCHDOG=4       # no measurement or no valve command in time
uint8 END_CONFLICT=5       # valve commands from a publisher the loop does not know
uint8 END_ABORTED=6        # ended by a service call
uint8 END_RESET=7          # reset while it ran
std_msgs/Header header
uint8 status
uint64 samples         # measurement samples published in this episode
string reason          # why it failed, empty otherwise
uint8 end              # END_* code of the reason
