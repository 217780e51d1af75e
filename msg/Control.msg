# Control input command.
# header.stamp: time the command was issued; header.frame_id: optional frame.
std_msgs/Header header
# Control vector, same ordering and units as ValueGrid.control_lo / control_hi.
float64[] u
