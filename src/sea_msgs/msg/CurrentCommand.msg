# A motor current command, and who produced it.
uint8 SOURCE_AGENT=0     # the PPO policy (trainer or evaluate)
uint8 SOURCE_PID=1       # the PID baseline
uint8 SOURCE_SAFETY=2    # the safety supervisor (on /current_cmd: what may reach the motor)
uint8 SOURCE_DRIVER=3    # the driver's own watchdog zero
uint8 SOURCE_SCRIPT=4    # a scripted test or bench command

# What the safety layer did to the request (on /current_cmd; on /agent/current_cmd LIMIT_NONE, or
# LIMIT_DISARMED for the agent's sign-off).
uint8 LIMIT_NONE=0       # passed through unchanged
uint8 LIMIT_SATURATION=1 # clipped to the agent's saturation (+-0.75 A)
uint8 LIMIT_BOUNDARY=2   # replaced by the restoring current (learning boundary)
uint8 LIMIT_ESTOP=3      # zero: e-stop limit latched
uint8 LIMIT_SHUTOFF=4    # zero: remote shutoff latched
uint8 LIMIT_STALE=5      # zero: sensor data or agent command too old
uint8 LIMIT_INVALID=6    # zero: NaN or infinite value in the inputs
uint8 LIMIT_CLAMP=7      # clipped by the hard current monitor (+-1.5 A)
uint8 LIMIT_DISARMED=8   # zero: supervisor not armed (start-up, or the agent signed off)
                         # On /agent/current_cmd: the agent's sign-off (it stops; no request)

std_msgs/Header header   # stamp: time the command was made
uint32 llc_seq           # LLC state sequence number of the observation this command answers
uint8 source             # SOURCE_* of the producer of this message
float64 current_a        # commanded motor current [A]
float64 requested_a      # current the agent asked for [A] (on /current_cmd; equals current_a elsewhere)
uint8 limit              # LIMIT_* applied by the safety layer
bool motor_enable        # false: the LLC must disable the motor power stage
bool llc_rearm           # true once after a successful re-arm: clears the LLC's latched e-stop
uint32 policy_version    # version of the policy weights that produced the request (0: not a policy)
