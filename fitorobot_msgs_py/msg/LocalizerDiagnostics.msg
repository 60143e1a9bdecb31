# Per-frame diagnostics of the vision localizer.

std_msgs/Header header
string method
float64 frame_time_ms
float64 ground_score
float64 pan_score
bool lost
uint32 lost_frames
uint32 rejected_outliers
uint32 rejected_messages
