# wiros extension: one bearing estimate with uncertainty, computed from one CSI frame.
# Angles are counter-clockwise from the array frame's +x axis, pointing toward the other end of the link.

std_msgs/Header header      # stamp: time of the source frame; frame_id: receiver array frame

string rx_id                # receiver id (router address)
uint8[] txmac               # transmitter MAC address, 6 bytes
uint8 chan                  # centre channel number
uint8 bw                    # bandwidth, MHz
int32 rssi                  # received signal strength, dBm (0 when unknown)
uint32 seq                  # raw 802.11 sequence-control field of the source frame

float64 aoa_rad             # angle of arrival in the receiver array frame, rad
float64 aod_rad             # angle of departure in the transmitter array frame, rad; NaN when has_aod is false
bool has_aod                # false when the transmitter has a single antenna
float64 sigma_aoa_rad       # 1-sigma uncertainty of aoa_rad, rad
float64 sigma_aod_rad       # 1-sigma uncertainty of aod_rad, rad; NaN when has_aod is false

string algorithm            # estimator name (fft, music, spotfi, ...)
bool calibrated             # true when a phase calibration was applied
