# A list of stations. Field-for-field compatible with upstream rf_msgs/AccessPoints.

std_msgs/Header header
Station[] aps
