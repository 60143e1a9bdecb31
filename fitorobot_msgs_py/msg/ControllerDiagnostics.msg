# Per-cycle diagnostics of a trajectory-tracking controller.

std_msgs/Header header
# Controller name and a short status word.
string controller
string status
# Tracking error in the robot frame (m, m, rad).
float64 e_x
float64 e_y
float64 e_theta
# Commanded right/left track speeds (m/s).
float64 v_r_cmd
float64 v_l_cmd
float64 compute_time_ms
bool saturated
bool params_clipped
uint32 rejected_messages
# Controller-specific extras as parallel arrays (e.g. LMI weights, Lyapunov level).
string[] keys
float64[] values
