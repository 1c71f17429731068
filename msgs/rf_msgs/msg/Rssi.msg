# wiros extension: received signal strength of one packet.

std_msgs/Header header

string rx_id                # receiver id (router address)
uint8[] txmac               # transmitter MAC address, 6 bytes
uint8 chan                  # centre channel number
int32 rssi                  # received signal strength, dBm
