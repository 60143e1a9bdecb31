# Estimated track slip of a tracked robot.

std_msgs/Header header
# Slip ratio of the right and left track (dimensionless).
float64 slip_right
float64 slip_left
# Mean of the two slip ratios.
float64 slip_mean
# Forward speed measured by the vision localizer (m/s).
float64 v_vision
# False when the estimate could not be computed for this sample.
bool valid
