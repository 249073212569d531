# State of the safety supervisor (latched topic /safety/status).
uint8 STATE_DISARMED=0   # start-up: no sensor data yet, zero current
uint8 STATE_ARMED=1      # agent commands pass, saturated to +-0.75 A
uint8 STATE_BOUNDARY=2   # |q| beyond the learning boundary: restoring current overrides the agent
uint8 STATE_ESTOP=3      # e-stop limit exceeded: zero current, latched until re-armed
uint8 STATE_SHUTOFF=4    # remote shutoff: zero current, motor disabled, latched until re-armed
uint8 STATE_STALE=5      # sensor data or agent command stale or invalid: zero current

std_msgs/Header header                  # stamp: time of this report
uint8 state                             # STATE_*
string state_name                       # e.g. "ARMED"
uint8 mechanism                         # CurrentCommand.LIMIT_* of the mechanism now acting
string reason                           # human-readable cause of the current state
builtin_interfaces/Time last_change     # time of the last state transition
uint32 transitions                      # number of state transitions since start
uint32 estop_count                      # e-stop trips since start
uint32 shutoff_count                    # remote shutoffs since start
uint32 boundary_count                   # learning-boundary entries since start
uint32 stale_count                      # entries into STALE since start
uint32 saturation_count                 # agent commands clipped to saturation since start
uint32 clamp_count                      # outputs clipped by the hard current monitor since start
uint32 rearm_count                      # successful re-arms since start
uint32 rearm_refused_count              # refused re-arm requests since start
bool motor_enabled                      # whether the supervisor lets the LLC power the motor
float64 q_rad                           # last joint angle seen [rad]
float64 force_n                         # last force seen [N]
