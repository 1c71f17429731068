# `wiros demo slam` (the default scenario): the office loop of wiros/sim/scenes/slam.yaml, run live as separate
# processes on loopback. Keys map 1:1 onto wiros.demo.scenario.DemoConfig.
scene: slam                  # shipped scene (or a scene YAML path)
duration_s: 60.0             # simulated seconds (`--duration` overrides)
quick_duration_s: 8.0        # with --quick
seed: 1                      # simulator seed (every router runs the same scene and seed)
# load: chosen so the whole graph keeps up on 2 cores
bw_mhz: 20                   # every radio at 20 MHz (64 subcarriers)
robot_rate_hz: 15.0          # robot frames per second (heard by every AP router on its channel)
ap_rate_hz: 10.0             # AP frames per second
device_rate_hz: 5.0          # IoT device frames per second (scenes with devices)
nss_mask: 1                  # report one spatial stream per frame (4 datagrams per frame instead of 16)
max_aps: 0                   # 0 = every AP of the scene
quick_max_aps: 3             # APs kept with --quick
impairments: {chain_offsets: false}   # deployed routers taken as calibrated (calibration has its own scenario)
# the kidnap: teleport at this fraction of the run; the truth jumps shift_s further along the loop, odometry does not
kidnap_at_frac: 0.5
kidnap_shift_s: 60.0
# bearing nodes (wiros/config/bearing_node.yaml documents every parameter)
algorithm: rx_svd
bearing_params: {rssi_threshold_dbm: -95.0, window: 5, window_s: 1.0, n_theta: 181, n_range: 40,
                 profile_period_s: 2.0}
offline_algorithms: []       # algorithms compared offline on the recorded CSI ([] = every registered one)
offline_max_frames: 200      # frames per algorithm (spread over the run)
# CSI nodes (wiros/config/csi_node.yaml): AP routers listen on the robot's channel; the robot follows the
# strongest AP (scan + auto switch), which yields the channel-switch events of the report
csi_params: {}
robot_csi_params: {channel: 36, scan_period_s: 0.0, auto_switch: false, switch_min_dwell_s: 8.0,
                   switch_margin_db: 3.0}
slam_params: {}              # e.g. slam.kf_dist_m: 0.3 (wiros/config/slam_node.yaml)
localizer_params: {}         # e.g. node.mode: track (wiros/config/localizer.yaml)
iot_params: {}
nodes: {bearing: true, slam: true, localizer: true, iot: true}
ssh: auto                    # auto = real sshd when root and /usr/sbin/sshd exist, else paramiko
start_lead_s: 4.0            # simulated time 0 is this long after the routers are launched
