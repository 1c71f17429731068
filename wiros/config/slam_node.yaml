# SLAM back end (apps/slam, package wiros_slam): `wiros slam` and the `slam_node` ROS 2 node.
# Section `slam` maps 1:1 onto wiros_slam.SlamConfig (keys ending in _deg are converted to the _rad field);
# section `node` holds ROS-only parameters. Every key can be overridden by a ROS parameter of the same dotted name
# (e.g. `-p slam.kf_dist_m:=0.3 -p node.aps_file:=aps.yaml`).
slam:
  kf_dist_m: 0.5                 # new keyframe after this distance ...
  kf_angle_deg: 20.0             # ... or this rotation ...
  kf_dt_s: 2.0                   # ... or this time
  odom_sigma_xy_per_m: 0.05      # odometry noise: xy sigma = this x distance of the increment
  odom_sigma_yaw_per_rad: 0.02   # yaw sigma = this x |turn| ...
  odom_sigma_yaw_per_m: 0.005    # ... + this x distance (random heading noise; the systematic part is the bias below)
  odom_sigma_min_xy_m: 0.005
  odom_sigma_min_yaw_rad: 0.002
  origin_sigma_xy_m: 0.001       # gauge: prior on the first keyframe at the first odometry pose (map = odom at start)
  origin_sigma_yaw_rad: 0.001
  robust: cauchy                 # cauchy | huber | none, on every bearing factor
  robust_k: 2.0                  # kernel constant, in sigmas
  bearing_sigma_min_deg: 2.0     # floor on a bearing's reported sigma
  bearing_sigma_scale: 1.0       # multiply reported sigmas; ~2 when errors are correlated over seconds (real data)
  min_rssi_dbm: -95.0            # bearings weaker than this are dropped (counted)
  bearing_min_interval_s: 0.5    # at most one bearing per (receiver, transmitter) link per this interval (counted
                                 #   as thinned; 0 = all): multipath errors persist for ~0.5-1 s of motion
  gate_k: 3.0                    # innovation gate in combined sigmas (measurement + prediction), once an AP is settled
  gate_after_factors: 40         # ... i.e. once it has this many bearing factors
  init_min_bearings: 30          # an AP is initialised from buffered bearings (RANSAC + Gauss-Newton) once it has
  init_min_parallax_deg: 30.0    # this many bearings, this much ray parallax,
  init_max_sigma_m: 3.0          # a position sigma below this (its bearings counted as correlated, see below)
  init_max_region_m: 10.0        # and its robot-side rays placing it within this radius at 2 sigma (0 = no check:
                                 #   rays from a short drive leave the range open; correlated errors fake precision)
  init_min_inlier_frac: 0.7      # and this inlier fraction
  init_max_obs: 400              # the initialisation uses an even subsample of at most this many buffered bearings
  init_every: 10                 # retry the initialisation every this many new bearings
  init_min_robot_side: 0         # and (without priors) at least this many robot-side bearings (0 = AP-side-only
                                 #   inits allowed; they are ill-posed on a short straight drive)
  ap_weak_prior_sigma_xy_m: 20.0 # weak prior added with each new AP (keeps iSAM2 well posed)
  ap_weak_prior_sigma_yaw_rad: 3.14159
  use_ap_priors: false           # true: use APS YAML position/yaw_deg as priors with the sigmas below
  ap_prior_sigma_xy_m: 0.5
  ap_prior_sigma_yaw_deg: 10.0
  robot_mount: {yaw_offset_deg: 0.0, lever_arm_m: [0.0, 0.0]}   # robot array on base_link
  robot_array_linear: false      # the robot's array is a y-axis linear array (mirror twins resolved by prediction)
  estimate_heading_bias: true    # estimate a constant odometry heading bias (rad per metre: wheel-radius mismatch)
  heading_bias_prior_rad_per_m: 0.005   # prior sigma of that bias
  relinearize_threshold: 0.02    # ISAM2Params: relinearise a yaw (rad) or the heading bias (rad/m) whose delta exceeds this
  relinearize_threshold_xy_m: 0.1  # ... and a translation (m) whose delta exceeds this
  relinearize_skip: 5            # ... checked every this many updates (1/0.01 is ~10x slower at 2,000 keyframes)
  relinearize_partial_check: true  # ... only in the part of the Bayes tree an update touches (the AP bias states
                                 #   below sit in every top clique)
  extra_updates_on_init: 3       # extra iSAM2 iterations after an AP enters the graph
  cov_refresh_keyframes: 10      # marginal covariances for gating are refreshed every this many keyframes
  reanchor_jump_m: 4.0           # relocalization fixes (node.relocalization_topic) this far from the SLAM pose ...
  reanchor_hold_s: 2.0           # ... for this long start a new segment (kidnap): prior at the fix, no odometry across
  reanchor_max_spread_m: 2.0     # ... provided those fixes fit the odometry (rigidly) within this RMS
  reanchor_jump_sigmas: 3.0      # ... only fixes whose jump exceeds this many of their own sigmas count
  reanchor_min_ap_dist_m: 1.5    # ... and none within this of an AP (mapped or known): fixes next to an AP are ill-conditioned
  reanchor_check_bearings: true  # ... and not when the AP-side bearings held meanwhile fit the map's pose better than
                                 #   the fixes' (a fix source misled by a reflection for seconds is not a kidnap)
  # real bearing errors (issue #15; the fit of the real WiROS recording, bench/RESULTS.md "Real bearing-error model")
  bearing_corr_length_m: 3.3     # errors correlated over this much travel: a link's bearing d m after its previous one
  bearing_corr_frac: 0.5         #   counts 1/k, k = (1-f) + f(1+r)/(1-r), r = exp(-d/L), f = this fraction of the
                                 #   variance (0 = independent bearings)
  link_bias_sigma_deg: 5.9       # per-AP bias of the robot-side bearings, estimated (prior sigma; 0 = none); the
                                 #   AP-side bias goes into the AP yaw
  sensor_pose_spacing_m: 2.0     # ... robot-side bearings attach to one "sensor pose" (a variable) per this much travel
  link_bias_walk_rad_per_sqrt_m: 0.0   # ... random walk of that bias from one pass by the AP to the next (0 = constant)
node:
  aps_file: ""                   # APS YAML (required): aps: [{id, rx_id, mac, position?, yaw_deg?, array?}]
  robot_id: robot                # rx_id of the robot's receiver: its bearings are robot-side
  robot_mac: ""                  # MAC the robot transmits from (AP-side bearings); empty = any non-AP transmitter
  odom_topic: /odom              # nav_msgs/Odometry in
  bearing_topics: [/bearing_estimate]   # rf_msgs/BearingEstimate in (robot-side and AP-side)
  relocalization_topic: ""       # geometry_msgs/PoseWithCovarianceStamped global fixes (e.g. /initialpose); "" = none
  relocalization_status_topic: "" # std_msgs/String status of the fix source (the localizer): fixes count only when "tracking"
  pose_topic: ~/pose             # geometry_msgs/PoseWithCovarianceStamped out, frame map, at every odometry message
  path_topic: ~/path             # nav_msgs/Path of the optimised keyframes, at every keyframe
  markers_topic: ~/ap_markers    # visualization_msgs/MarkerArray: AP positions (spheres), yaws (arrows), labels
  map_to_odom_topic: ~/map_to_odom   # geometry_msgs/TransformStamped map -> odom (no tf2 on PyPI)
  map_frame: map
  odom_frame: odom
