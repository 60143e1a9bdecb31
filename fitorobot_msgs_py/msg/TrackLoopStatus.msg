# Status of the inner track-speed control loops.

std_msgs/Header header
float64 setpoint_right
float64 setpoint_left
float64 effort_right
float64 effort_left
bool braking
uint32 command_timeouts
uint32 rejected_messages
