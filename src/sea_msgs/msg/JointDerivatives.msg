# Joint velocity and acceleration, forward Euler from the absolute joint encoder.
std_msgs/Header header   # stamp: same stamp as the /joint_states message of this tick
uint32 llc_seq           # sequence number of the LLC state datagram it came from
float64 q_dot_rad_s      # joint velocity [rad/s]
float64 q_ddot_rad_s2    # joint acceleration [rad/s^2]
