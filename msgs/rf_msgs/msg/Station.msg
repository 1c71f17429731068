# A wireless station (for example an access point) that can be detected and used as a landmark.
# Field-for-field compatible with upstream rf_msgs/Station.

std_msgs/Header header
uint8[6] mac                # MAC address
int32 channel               # channel number the station was seen on
int32 rssi                  # received signal strength, dBm
