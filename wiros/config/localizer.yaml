# Kidnapped-robot localizer (apps/kidnapped): `wiros localize` and the `localizer` ROS node.
# Section `localizer` maps 1:1 onto kidnapped.config.LocalizerConfig; section `node` holds ROS-only parameters.
localizer:
  # --- snapshot mode (global fix, no prior) ---
  window_s: 3.0              # bearings older than this (s) are not used for a fix
  per_ap: all                # all = each AP's newest bearings in the window (up to max_per_ap); latest = sample-and-hold
                             #   of each AP's newest bearing (the former default; bench/RESULTS.md, issue #15)
  max_per_ap: 16             # cap on bearings per AP when per_ap = all
  per_ap_weight: one         # one = an AP's bearings in the window share one bearing's information (real AoA errors
                             #   persist for metres, so they do not average); each = every bearing counts fully
  min_aps: 2                 # a fix needs bearings from at least this many APs
  robust: cauchy             # cauchy | huber | none (kernel on whitened angular residuals)
  robust_k: 1.5              # kernel constant, in sigmas (snapshot)
  sigma_floor_deg: 1.0       # lower bound on a bearing's sigma
  endfire_inflation: true    # linear arrays: sigma / cos(aoa) (beam widens toward endfire)
  endfire_limit_deg: 70.0    # ... capped at this |aoa|
  mirror: none               # none | mixture (nearer of aoa and 180-aoa for linear arrays; use when robots may be behind an AP)
  region_margin_m: 3.0       # search region = AP bounding box grown by this margin
  n_iter: 15                 # robust Gauss-Newton iterations per start
  speed_prior_m_s: 0.3       # held bearings of age a get sigma^2 + (v a / range)^2
  link_bias: calibrate       # calibrate | none: each link's constant AoA offset estimated online from the fixes so far
                             #   (kidnapped.linkbias; one free position per epoch + one bias per AP, robust, causal) and
                             #   subtracted. Real recording: snapshot median 1.058 -> 0.885 m (bench/RESULTS.md, #15)
  link_bias_prior_deg: 6.0   # prior sigma of a link's bias (the real links' spread: 5.7 deg)
  link_bias_epoch_s: 1.0     # one summary per AP (median AoA) per epoch
  link_bias_update_s: 5.0    # re-calibration period (s); bearings use the last update before them
  link_bias_horizon_s: 300.0 # epochs older than this are forgotten (s)
  link_bias_corr_s: 6.0      # correlation time of a link's residuals (s): the prior counts against one per this
  link_bias_min_epochs: 10   # no correction before this many epochs with >= 3 APs
  # --- track mode (fixed-lag smoother) ---
  keyframe_s: 0.2            # robot position keyframe period (s); one output fix per keyframe
  lag_s: 3.0                 # smoother lag (s)
  walk_sigma_m_rts: 0.3      # random-walk motion prior, m / sqrt(s)
  track_robust_k: 0.6        # Cauchy constant of the track-mode bearing factors, in sigmas (narrow: real AoA errors are
                             #   heavy-tailed and persistent; 0.5-0.8 measured best on real data, see bench/RESULTS.md)
  gate_sigmas: 4.0           # bearings whose residual exceeds this many predicted sigmas are gated out
  lost_window_s: 3.0         # window of the lost rule (s)
  lost_inlier_fraction: 0.3  # lost when fewer inliers than this in the window ...
  lost_jump_m: 3.0           # ... or the snapshot fix disagrees by more than this for lost_window_s
  output_lag_s: 1.0          # fixes are the smoothed estimate this long after their stamp (0 = causal/filtered);
                             #   the node publishes each pose once, output_lag_s late, stamped with its own time
  ap_yaw_sigma_deg: 10.0     # prior sigma on each AP's array yaw (self-calibrated online; kept across re-inits)
  track_per_ap: latest       # per_ap of the snapshot fixes track mode starts, re-starts and checks itself with
  track_link_bias: none      # link_bias of track mode (calibrate measured worse there: its AP-yaw self-calibration
                             #   already absorbs the offsets; real recording 0.771 -> 0.891 m)
  track_cov_floor: snapshot  # snapshot = reported covariance = smoother's + the snapshot fix's there (the smoother
                             #   counts every bearing as independent; none = the smoother's alone, 2-sigma coverage
                             #   0.3-0.4 on the real-error model against 0.8-0.9)
  motion: random_walk        # random_walk | constant_velocity (CV measured worse on the real data)
  accel_sigma_m_s2: 0.2      # constant_velocity: velocity random walk, m/s per sqrt(s)
  adaptive_sigma: false      # scale each AP's sigma by its recent innovation spread (measured worse on real data)
  adaptive_window: 300       # innovations per AP for adaptive_sigma
  # --- track mode with wheel odometry (`wiros localize --odom`, the node's node.odom_topic) ---
  track_odometry: auto       # auto = when odometry is given, the track's keyframes are Pose2 joined by odometry (and
                             #   its AoA errors averaged over metres of travel); none = the motion prior above always
  odom_lag_s: 20.0           # smoother lag with odometry (s): errors persist for metres, so the window spans several
  odom_sigma_xy_per_m: 0.05  # odometry xy sigma = this x distance of the increment (as slam_node.yaml)
  odom_sigma_yaw_per_rad: 0.02   # yaw sigma = this x |turn| ...
  odom_sigma_yaw_per_m: 0.005    # ... + this x distance
  odom_sigma_min_xy_m: 0.005
  odom_sigma_min_yaw_rad: 0.002
  odom_robust_k: 1.5         # Cauchy constant of the odometry track's bearing factors, in (decorrelated) sigmas
  odom_heading_extent_m: 1.0 # the map heading of the odometry is fitted (rotation of the odometry path onto the
                             #   fixes) once the segment's path spans this RMS radius (m); until then the motion prior
  bearing_corr_length_m: 3.3 # AoA errors correlated over this much travel (the real-error model's slow part, as
  bearing_corr_frac: 0.5     #   slam_node.yaml): a keyframe's mean bearing d m after the AP's previous one counts 1/k,
                             #   k = (1-f) + f(1+r)/(1-r), r = exp(-d/L), f = this fraction of the error variance
node:                        # ROS-only parameters of the `localizer` node (apps/kidnapped/node.py)
  mode: track                # snapshot | track
  robot_id: ""               # robot MAC (the AP-side bearings' txmac); empty = any transmitter
  aps_file: ""               # APS YAML (required): aps: [{id, rx_id, mac, position: [x, y], yaw_deg, array}]
  bearing_topics: [/bearing_estimate]  # rf_msgs/BearingEstimate topics of the AP-side bearing nodes
  upstream_bearing_topics: [""]        # upstream rf_msgs/Bearing topics (fallback; ap_id = index in aps_file)
  default_sigma_deg: 7.0     # sigma for upstream rf_msgs/Bearing (which carries none)
  pose_topic: initialpose    # geometry_msgs/PoseWithCovarianceStamped out (AMCL / Nav2 initial pose)
  odom_topic: ""             # nav_msgs/Odometry in (e.g. /odom; empty = none): track mode uses the wheel odometry
  status_topic: ~/status     # std_msgs/String: waiting | tracking | lost (on change and every status_period_s)
  frame_id: map              # frame of the published pose
  status_period_s: 1.0       # status re-publish period (s)
