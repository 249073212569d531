# Ground truth of the simulated plant (sea_sim only; never used by the driver or the agent).
std_msgs/Header header
float64 q_true_rad            # true joint angle [rad] (no encoder offset, no quantization)
float64 q_dot_true_rad_s      # true joint velocity [rad/s]
float64 q_measured_rad        # joint angle the encoder reports [rad] (with slip offset)
float64 encoder_offset_rad    # accumulated encoder slip [rad]
float64 force_true_n          # true spring force at the sensor, without noise [N]
float64 motor_pos_rad         # motor shaft angle [rad]
float64 motor_current_a       # current actually flowing in the motor [A]
float64 commanded_current_a   # last current setpoint the LLC received [A]
bool motor_enabled            # power stage enabled
bool estop_latched            # LLC e-stop latched
bool power_switch_on          # emergency stop switch closed (motor power available)
uint32 status_flags           # LLC status flags as sent in the state datagram
