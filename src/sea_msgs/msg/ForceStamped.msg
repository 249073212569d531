# A force measured or desired along the actuator axis.
std_msgs/Header header   # stamp: time of the LLC sample this force belongs to
uint32 llc_seq           # sequence number of the LLC state datagram it came from (0: not from the LLC)
float64 force_n          # force [N], positive = actuator pushing (extension)
