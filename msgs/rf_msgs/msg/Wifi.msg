# One MIMO channel-state-information (CSI) measurement reported by a WiFi receiver.
# Field-for-field compatible with upstream rf_msgs/Wifi.
#
# CSI layout: an (n_sub x n_rows x n_cols) complex matrix flattened in column-major (Fortran) order,
# i.e. flat index = sub + n_sub * row + n_sub * n_rows * col (row = receive chain, col = transmit stream).

std_msgs/Header header      # stamp: receive time of the frame; frame_id: receiver id

uint8 ap_id                 # index of the receiving access point (0 when unused)
uint8[] txmac               # transmitter MAC address, 6 bytes

uint8 chan                  # centre channel number

uint32 n_sub                # number of subcarriers (FFT size)
uint8 n_rows                # matrix rows: receive chains
uint8 n_cols                # matrix columns: transmit spatial streams

uint8 bw                    # bandwidth, MHz (20, 40, 80)

uint8 mcs                   # modulation and coding scheme index (0 when unknown)

int32 rssi                  # received signal strength, dBm (0 when unknown)

uint32 fc                   # 802.11 frame-control byte
uint32 seq_num              # raw 802.11 sequence-control field

float64[] csi_real          # real parts, n_sub * n_rows * n_cols values
float64[] csi_imag          # imaginary parts, same layout

string rx_id                # receiver id (router address)

uint32 msg_id               # free running message counter (0 when unused)
