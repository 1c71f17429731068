# wiros extension: metadata of a bearing profile published as sensor_msgs/Image with the same header stamp.
# Image rows index range (or time of flight), columns index angle; for kind "aoa" the image has one row.

std_msgs/Header header

string rx_id                # receiver id (router address)
uint8[] txmac               # transmitter MAC address, 6 bytes
string algorithm            # estimator that produced the profile

string kind                 # "aoa_tof" | "aoa" | "mag_phase"

float64 theta_min_rad       # angle of the first column, rad
float64 theta_max_rad       # angle of the last column, rad
uint32 n_theta              # number of columns

float64 range_min_m         # range (time of flight times c) of the first row, m
float64 range_max_m         # range of the last row, m
uint32 n_range              # number of rows
