# `wiros demo` / `wiros demo slam` (the default scenario): the 194 m office loop of wiros/sim/scenes/slam.yaml (the #6
# SLAM acceptance scene), run live as separate processes on loopback. The robot drives the loop at 2 m/s (the
# scene's 1 m/s would take 200 s; odometry drift is per metre, so one loop drifts the same ~7 m RMS), the loop closes
# at t = 98 s and the kidnap comes just after: SLAM's criterion (ATE >= 6x smaller than odometry) is about a closed
# loop with > 3 m of drift. 3 m/s (90 s) was measured worse: fewer bearings per metre, AP median 0.52-0.84 m.
# Keys map 1:1 onto wiros.demo.scenario.DemoConfig.
scene: slam                  # shipped scene (or a scene YAML path)
duration_s: 120.0            # simulated seconds (`--duration` overrides); < 100 s does not close the loop
quick_duration_s: 8.0        # with --quick
seed: 1                      # simulator seed (every router runs the same scene and seed)
# load: chosen so the whole graph keeps up on 2 cores
bw_mhz: 20                   # every radio at 20 MHz (64 subcarriers)
robot_rate_hz: 15.0          # robot frames per second (heard by every AP router on its channel)
ap_rate_hz: 10.0             # AP frames per second
device_rate_hz: 10.0         # IoT device frames per second (the robot passes each device in a few seconds)
nss_mask: 1                  # report one spatial stream per frame (4 datagrams per frame instead of 16)
robot_speed_mps: 2.0         # the scene's robot drives its loop at 1 m/s (null keeps that)
max_aps: 0                   # 0 = every AP of the scene
quick_max_aps: 3             # APs kept with --quick
impairments: {chain_offsets: false}   # deployed routers taken as calibrated (calibration has its own scenario)
# the kidnap: teleport at this fraction of the run (t = 102 s, just after the loop closed); the truth jumps shift_s
# further along the loop (60 m, round a corner: ~40 m in a straight line), odometry does not; 18 s are left to
# re-localize
kidnap_at_frac: 0.85
kidnap_shift_s: 30.0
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
# CSI nodes (wiros/config/csi_node.yaml): AP routers listen on the robot's channel; the robot follows the
# strongest AP (scan + auto switch), which yields the channel-switch events of the report
csi_params: {}
# the robot's receiver scans every 5 s (10 m of corridor) and follows the strongest AP (its channel): robot-side
# bearings to the AP it follows (only APs on its current channel are heard) and the channel-switch events of the
# report. It keeps beaconing on 36 (the AP routers listen there).
# A scan holds the scene clock (router commands take no scene time), so waiting for beacons (scan_settle_s)
# would only cost wall time: the virtual router reports the scan at once.
robot_csi_params: {channel: 36, scan_period_s: 5.0, scan_settle_s: 0, auto_switch: true, switch_min_dwell_s: 4.0,
                   switch_margin_db: 3.0, switch_lock_mac: false}   # no MAC lock: the IoT devices stay audible
# SLAM (wiros/config/slam_node.yaml; dotted section.key): the bearing nodes' sigmas include the 20 MHz multipath
# floor (6.2 deg, wiros.bearing.pipeline.MULTIPATH_FLOOR_DEG, fitted per bearing on this scene among others); their
# errors persist along metres of corridor, longer than the 0.5 s (1 m) thinning, so SLAM scales the sigmas by 2
# (offline replays of four runs: AP median 0.27-0.34 m and ATE 0.18-0.42 m at 2.0, against 0.39-0.52 m and
# 0.48-0.79 m unscaled; 1.6 and 2.5 came out alike; kept with the correlation weighting and link-bias states of
# issue #15 on, 2026-12-17, one full demo each: 33.9x / APs 0.40 m at 2.0, 5.5x / 1.08 m at 1.0); APs enter the
# map only with robot-side bearings (AP-side-only inits on 30 m of straight corridor came out 9-32 m off with
# sub-metre claimed sigma); the kidnap jumps ~40 m, the localizer's fixes are ~1.4 m off (median): re-anchor on 8 m
slam_params: {slam.bearing_sigma_scale: 2.0, slam.init_min_robot_side: 10, slam.reanchor_jump_m: 8.0,
              slam.reanchor_hold_s: 3.0, slam.reanchor_max_spread_m: 3.0}
# localizer (wiros/config/localizer.yaml): its motion prior was fitted on the real data (a robot at ~0.3 m/s); this
# robot drives at 2 m/s: random walk 2 m/sqrt(s), held bearings age at 2 m/s
localizer_params: {localizer.walk_sigma_m_rts: 2.0, localizer.speed_prior_m_s: 2.0}
iot_params: {}               # e.g. mapper.min_bearings: 10 (wiros/config/iot_mapper.yaml)
# static transmitters added to the scene for the IoT mapper (single antenna, on the channel the robot hears early on)
devices:
  - {id: plug, mac: "02:00:00:00:02:01", position: [7.0, 0.3], array: single, channel: 36, tx_power_dbm: 15}
  - {id: camera, mac: "02:00:00:00:02:02", position: [21.0, 2.8], array: single, channel: 36, tx_power_dbm: 15}
  - {id: phone, mac: "02:00:00:00:02:03", position: [27.0, 0.4], array: single, channel: 36, tx_power_dbm: 15}
nodes: {bearing: true, slam: true, localizer: true, iot: true}
ssh: auto                    # auto = real sshd when root and /usr/sbin/sshd exist, else paramiko
start_lead_s: 4.0            # wall seconds between the graph being up and the scene clock starting
