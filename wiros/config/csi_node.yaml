# wiros csi_node parameters (ROS 2 params-file format). Every parameter, with its default.
#   ros2 run wiros_csi csi_node --ros-args --params-file csi_node.yaml
#   python -m wiros.ros.csi_node --ros-args -r __ns:=/router1 --params-file csi_node.yaml   # one node per router
# Types are fixed by the defaults: write floats with a decimal point (scan_period_s: 5.0, not 5).
# Invalid values: the node logs why and exits with status 2. Publishes csi, rssi, status, aps, channel_switch;
# serves configure_csi (all relative to the node's namespace). csi and rssi are built and published only while
# someone subscribes to them. With bearings: true also bearing_estimate, bearing (while subscribed) and
# bearing_status (per (rx_id, chan, bw): frames in, bearings out, drops by reason).
/**:
  ros__parameters:
    # --- Router SSH. The password is best given in ssh_password_file or $WIROS_SSH_PASSWORD (never on a command line).
    router_host: ""                         # router address or host name for SSH (required when configure_router is true)
    ssh_port: 22                            # router SSH port
    ssh_user: "admin"                       # router SSH user
    ssh_key_file: ""                        # private key file for SSH (preferred over a password)
    ssh_password: ""                        # SSH password (discouraged: visible on the ROS graph; use ssh_password_file)
    ssh_password_file: ""                   # file holding the SSH password (first line)
    known_hosts_file: "~/.ssh/known_hosts"  # known_hosts file used to verify the router's host key
    trust_new_host_key: false               # accept and record the key of a router not yet in known_hosts
    ssh_connect_timeout_s: 5.0              # SSH connect/handshake timeout, s
    ssh_command_timeout_s: 30.0             # timeout of one router command, s
    retry_attempts: 5                       # attempts per router operation (transient errors only)
    retry_base_delay_s: 0.5                 # first retry delay, doubled per attempt, s
    retry_max_delay_s: 10.0                 # cap of the retry delay, s
    # --- Capture (receiver mode). Changeable at run time with the configure_csi service (or SetParameters on channel/bw/mac_filter).
    configure_router: true                  # configure the router over SSH (false: only receive)
    channel: 157                            # control channel to capture on
    bw: 80                                  # bandwidth, MHz (20, 40, 80)
    mac_filter: ""                          # transmitter filter: '', full MAC, 'aa:bb:*:*:*:*' or a prefix 'aa:bb:cc'
    core_mask: 15                           # receive chains to report (bit mask 1..15)
    nss_mask: 15                            # spatial streams to report (bit mask 1..15)
    # --- Transmitter mode: inject a beacon the other routers can measure.
    beacon_period_ms: 0                     # transmitter mode: inject a beacon every N ms (0 = off)
    beacon_nss: 4                           # spatial streams of the injected beacon (1..4; 1..3 on 2.4 GHz)
    beacon_mac: ""                          # addr2 of the injected beacon ('' = 11:11:11 + 3 bytes derived from host and node name)
    # --- AP scans and automatic channel switching (hysteresis: margin AND dwell must both be met).
    scan_period_s: 0.0                      # scan for access points every N s (0 = off; each scan interrupts CSI for scan_settle_s)
    scan_settle_s: 3                        # seconds between 'wl scan' and 'wl scanresults'
    auto_switch: false                      # follow the strongest access point (needs scan_period_s > 0)
    switch_margin_db: 6.0                   # hysteresis: a new AP must be this much stronger than the current one, dB
    switch_min_dwell_s: 5.0                 # hysteresis: minimum time on one AP before switching away, s
    switch_stale_after_s: 30.0              # an AP not heard for this long is considered gone, s
    switch_lock_mac: true                   # after a switch, filter CSI to the target AP's MAC
    switch_bw: 0                            # bandwidth after a switch, MHz (0 = the AP's bandwidth)
    # --- UDP reception.
    udp_bind_address: "0.0.0.0"             # local address of the CSI UDP socket
    udp_port: 5500                          # local port of the CSI UDP socket
    udp_rcvbuf_bytes: 4194304               # requested socket receive buffer, bytes
    router_address: ""                      # only datagrams from this address are accepted ('' = router_host)
    frame_timeout_s: 0.05                   # emit an incomplete frame after this long, s
    rx_id: ""                               # receiver id put in every message ('' = router address)
    # --- Health.
    status_period_s: 1.0                    # period of the status topic, s
    scene_clock_file: ""                    # a simulator's shared scene clock (wiros.sim.simclock file, the demo's): frame stamps and timed decisions on it instead of the node clock ('' = node clock)
    publish_depth: 10                       # history depth of the csi publisher (reliable: how far a subscriber may fall behind)
    reconfigure_after_s: 10.0               # re-apply the router configuration after this long without frames, s (0 = off; recovers from a router reboot)
    service_timeout_s: 60.0                 # how long configure_csi waits for the router, s
    # --- In-process bearings (no separate bearing node, no Wifi message in between). The bearing.* parameters are
    # bearing_node's (same meaning and default, see bearing_node.yaml); used only with bearings: true.
    bearings: false                         # estimate bearings in this process and publish bearing_estimate beside csi (parameters bearing.*, as in bearing_node.yaml; no separate bearing node needed)
    bearings_batch_s: 0.1                   # in-process bearings: frames wait up to this long to be estimated as one batch, s (CPU per frame falls with the batch; adds up to this much latency, also to csi)
    bearing.array: "rtac86u_ula"            # receive array: preset name (rtac86u_ula, square_0019) or array YAML path
    bearing.algorithm: "full_svd"           # estimator: one of aoa_only, aod, fft, full_svd, music, rx_svd, spotfi
    bearing.calibration: ""                 # calibration file(s)/directory(ies), separated by ':' or ',' ('' = none, uncalibrated)
    bearing.require_calibration: false      # drop frames whose (rx_id, chan, bw) has no calibration
    bearing.tx_array: ""                    # transmitter array (preset or YAML) for AoD of MIMO transmitters ('' = no AoD)
    bearing.rssi_threshold_dbm: -65.0       # drop frames below this RSSI, dBm (frames without RSSI are kept)
    bearing.window: 10                      # frames per transmitter window (1 for a fast-turning robot)
    bearing.window_s: 2.0                   # maximum age of a frame in the window, s
    bearing.max_transmitters: 256           # transmitter windows kept (least recently heard evicted)
    bearing.ttl_s: 30.0                     # forget a transmitter after this long without frames, s
    bearing.n_theta: 181                    # angle grid points
    bearing.range_min_m: -20.0              # first relative path length of the range grid, m
    bearing.range_max_m: 60.0               # last relative path length of the range grid, m
    bearing.n_range: 100                    # range grid points
    bearing.frame_id: ""                    # frame_id of published messages ('' = the receiver's rx_id)
    bearing.sigma_floor_deg: -1.0           # multipath sigma floor added in quadrature, deg (< 0: per bandwidth, 13 at 20 MHz from real rooms; the simulator's scenes need about 6)
