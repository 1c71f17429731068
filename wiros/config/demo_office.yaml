# `wiros demo office`: a small office floor (wiros/sim/scenes/demo_office.yaml: a 64 m corridor loop, six APs
# 3.5-4.5 m from it, three IoT devices), run live as separate processes on loopback; the default scenario is `slam`.
# The robot drives one loop in the minute (1 m/s), so SLAM closes it; odometry drifts too little there for the 6x
# criterion, which the report marks n/a. Keys map 1:1 onto wiros.demo.scenario.DemoConfig.
scene: demo_office           # shipped scene (or a scene YAML path)
duration_s: 60.0             # simulated seconds (`--duration` overrides)
quick_duration_s: 8.0        # with --quick
seed: 1                      # simulator seed (every router runs the same scene and seed)
# load: chosen so the whole graph keeps up on 2 cores
bw_mhz: 20                   # every radio at 20 MHz (64 subcarriers)
robot_rate_hz: 15.0          # robot frames per second (heard by every AP router on its channel)
ap_rate_hz: 10.0             # AP frames per second
device_rate_hz: 5.0          # IoT device frames per second
nss_mask: 1                  # report one spatial stream per frame (4 datagrams per frame instead of 16)
max_aps: 0                   # 0 = every AP of the scene
quick_max_aps: 3             # APs kept with --quick
impairments: {chain_offsets: false}   # deployed routers taken as calibrated (calibration has its own scenario)
# the kidnap: at half time (t = 30 s, robot at the end of the right corridor) the truth jumps 10 s further along
# the loop (~8 m, round the corner into the top corridor); odometry does not see it. The truth still passes the
# start again before t = 60 s, so the loop closes.
kidnap_at_frac: 0.5
kidnap_shift_s: 10.0
# bearing nodes (wiros/config/bearing_node.yaml documents every parameter)
algorithm: rx_svd
# sigma_floor_deg 6.2: the simulator's 20 MHz multipath floor (bench/bench_sigma_floor.py); real rooms need 13
# (the node's default, bench/RESULTS.md "Real captures"): the simulated links are cleaner than real ones
bearing_params: {rssi_threshold_dbm: -95.0, window: 5, window_s: 1.0, n_theta: 181, n_range: 40, sigma_floor_deg: 6.2,
                 profile_period_s: 2.0}
offline_algorithms: []       # algorithms compared offline on the recorded CSI ([] = every registered one)
offline_max_frames: 200      # frames per algorithm (spread over the run)
# the report also replays the run offline with the bearings redrawn from this error model (fitted to the real
# WiROS recording; wiros.demo.real_errors): what a real room is likely to give. "" = off
real_error_model: wiros_real
csi_params: {}               # AP CSI nodes (wiros/config/csi_node.yaml): they listen on the robot's channel (36)
# the robot's receiver scans every 8 s and follows the strongest AP (its channel): robot-side bearings to the AP it
# follows and to the devices on that channel (no MAC lock), and the channel-switch events of the report. It keeps
# beaconing on 36 (the AP routers listen there).
# A scan holds the scene clock (router commands take no scene time), so waiting for beacons (scan_settle_s)
# would only cost wall time: the virtual router reports the scan at once.
robot_csi_params: {channel: 36, scan_period_s: 8.0, scan_settle_s: 0, auto_switch: true, switch_min_dwell_s: 6.0,
                   switch_margin_db: 3.0, switch_lock_mac: false}
# SLAM (wiros/config/slam_node.yaml; dotted section.key): the bearing nodes' sigmas include the 20 MHz multipath
# floor (6.2 deg, wiros.bearing.pipeline.MULTIPATH_FLOOR_DEG, fitted on other scenes with 20-45 m links); this
# scene's links are 3.5-12 m and its live errors ~2.2 deg median (robust sigma ~3.3 deg, correlated over seconds):
# scale 0.65 -> ~4 deg. Odometry noise matched to the demo's wheel odometry (wiros.sim.motion.OdometryNoise,
# measured on a recording: ~3 mm per 0.7 m, heading error mostly the constant bias SLAM estimates); the default
# 0.05 m/m is ~10x too loose and let every noisy bearing drag the pose (SLAM lost to odometry). APs also enter the
# map from AP-side bearings alone (the robot only follows 3 of the 6 APs; parallax/sigma checks guard the init).
# The kidnap jumps ~8 m: re-anchor on 4 m
# held for 2 s, only on trustworthy fixes (localizer tracking, jump > 3 sigma, not near an AP; SlamBackend.offer_fix)
# This scene was tuned with the back end as it was before issue #15, and keeps it: the real-bearing-error features
# (correlation weighting, link-bias states, the AP-init ray region and sigma, the re-anchor bearing check;
# SlamConfig.before_issue15) off. With them on, the office run of tests/test_cross_host.py mapped 2 of its 3 APs (the
# third not yet initialised). The report's offline real-error replay runs the packaged defaults.
slam_params: {slam.bearing_sigma_scale: 0.65, slam.init_min_robot_side: 0, slam.odom_sigma_xy_per_m: 0.01,
              slam.odom_sigma_yaw_per_m: 0.002, slam.reanchor_jump_m: 4.0,
              slam.reanchor_hold_s: 2.0, slam.reanchor_max_spread_m: 2.0,
              slam.bearing_corr_length_m: 0.0, slam.link_bias_sigma_deg: 0.0, slam.init_max_region_m: 0.0,
              slam.init_max_sigma_m: 0.75, slam.relinearize_partial_check: false,
              slam.reanchor_check_bearings: false}
# localizer (wiros/config/localizer.yaml): its motion prior was fitted on the real WiROS data (a robot at
# ~0.3 m/s); this robot drives at 1 m/s, so the random walk is 1 m/sqrt(s) and held bearings age at 1 m/s
# (replayed offline on recorded demo runs: median error 0.68 -> 0.32 m office, 3.6 -> 1.9 m slam)
localizer_params: {localizer.walk_sigma_m_rts: 1.0, localizer.speed_prior_m_s: 1.0}
iot_params: {}               # e.g. mapper.min_bearings: 10 (wiros/config/iot_mapper.yaml)
# static single-antenna transmitters for the IoT mapper, each on the channel of the AP next to it, so the robot
# hears it while it follows that AP
devices:
  - {id: plug, mac: "02:00:00:00:02:01", position: [8.0, 4.5], array: single, channel: 36, tx_power_dbm: 15}
  - {id: camera, mac: "02:00:00:00:02:02", position: [19.0, 7.0], array: single, channel: 100, tx_power_dbm: 15}
  - {id: phone, mac: "02:00:00:00:02:03", position: [4.5, 10.5], array: single, channel: 132, tx_power_dbm: 15}
nodes: {bearing: true, slam: true, localizer: true, iot: true}
ssh: auto                    # auto = real sshd when root and /usr/sbin/sshd exist, else paramiko
start_lead_s: 4.0            # wall seconds between the graph being up and the scene clock starting
