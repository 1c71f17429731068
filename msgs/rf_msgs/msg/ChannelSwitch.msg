# wiros extension: a receiver changed channel (for example to follow a target transmitter).

std_msgs/Header header      # stamp: time the switch completed

string rx_id                # receiver id (router address)
int32 from_channel          # previous channel number
int32 to_channel            # new channel number
uint8[] target_mac          # MAC address that motivated the switch (empty when none), 6 bytes
float64 downtime_s          # time without CSI during the switch, s
string reason               # why the switch happened (e.g. "scan", "follow_target", "service")
