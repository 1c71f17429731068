# Angle-of-arrival measurements computed from one Wifi message.
# Field-for-field compatible with upstream rf_msgs/Bearing; see BearingEstimate for the extended form.

std_msgs/Header header

uint8 ap_id                 # index of the receiving access point
uint8[] txmac               # transmitter MAC address, 6 bytes
uint8 n_tx                  # number of transmitter antennas
uint8 n_rx                  # number of receiver antennas
uint32 seq                  # 802.11 sequence number of the source packet

int32[] rssi                # received signal strength per receive chain, dBm

float64[] aoa               # angle(s) of arrival, rad, in the receiver array frame
