# wiros extension: periodic health report of a CSI receiver node.

std_msgs/Header header

string rx_id                # receiver id (router address)
uint64 datagrams_received   # UDP datagrams received since start
uint64 frames_published     # frames assembled since start (published on `csi` while it has subscribers); bearing_status: bearings published

string[] drop_reasons       # reasons datagrams were dropped (decode error keys)
uint64[] drop_counts        # drops per reason, same order as drop_reasons

float64 frame_rate_hz       # recent rate of published frames, Hz

uint8 chan                  # centre channel number
int32 control_channel       # control (primary 20 MHz) channel number
uint8 bw                    # bandwidth, MHz

string state                # "starting" | "streaming" | "configuring" (a router command runs) | "reconnecting" | "stopped" | "error"
string message              # human readable detail of the state

bool calibration_loaded     # a phase calibration for (rx_id, chan, bw) is loaded
string calibration_state    # e.g. "none", "loaded", "stale", "collecting"

float64 lag_s               # the most any input processed since the last status lagged the node's clock, s (0: idle)
