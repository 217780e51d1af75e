# System state sample.
# header.stamp: time at which the state was measured; header.frame_id: state frame.
std_msgs/Header header
# State vector, ordered and in units as in ValueGrid.axis_names / axis_units.
float64[] x
