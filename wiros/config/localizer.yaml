# Kidnapped-robot localizer (apps/kidnapped): `wiros localize` and the `localizer` ROS node.
# Section `localizer` maps 1:1 onto kidnapped.config.LocalizerConfig; section `node` holds ROS-only parameters.
localizer:
  # --- snapshot mode (global fix, no prior) ---
  window_s: 3.0              # bearings older than this (s) are not used for a fix
  per_ap: latest             # latest = sample-and-hold of each AP's newest bearing; all = every bearing in the window
  max_per_ap: 16             # cap on bearings per AP when per_ap = all
  min_aps: 2                 # a fix needs bearings from at least this many APs
  robust: cauchy             # cauchy | huber | none (kernel on whitened angular residuals)
  robust_k: 1.5              # kernel constant, in sigmas
  sigma_floor_deg: 1.0       # lower bound on a bearing's sigma
  endfire_inflation: true    # linear arrays: sigma / cos(aoa) (beam widens toward endfire)
  endfire_limit_deg: 70.0    # ... capped at this |aoa|
  mirror: none               # none | mixture (nearer of aoa and 180-aoa for linear arrays; use when robots may be behind an AP)
  region_margin_m: 3.0       # search region = AP bounding box grown by this margin
  n_iter: 15                 # robust Gauss-Newton iterations per start
  speed_prior_m_s: 0.3       # held bearings of age a get sigma^2 + (v a / range)^2
  # --- track mode (fixed-lag smoother) ---
  keyframe_s: 0.2            # robot position keyframe period (s); one output fix per keyframe
  lag_s: 3.0                 # smoother lag (s)
  walk_sigma_m_rts: 0.3      # random-walk motion prior, m / sqrt(s)
  gate_sigmas: 4.0           # bearings whose residual exceeds this many predicted sigmas are gated out
  lost_window_s: 3.0         # window of the lost rule (s)
  lost_inlier_fraction: 0.3  # lost when fewer inliers than this in the window ...
  lost_jump_m: 3.0           # ... or the snapshot fix disagrees by more than this for lost_window_s
  output_lag_s: 0.0          # reserved: 0 = causal (filtered) output
  ap_yaw_sigma_deg: 10.0     # prior sigma on each AP's array yaw (self-calibrated online in track mode)
node:
  mode: track                # snapshot | track
  robot_id: ""               # robot MAC; empty = any transmitter
  aps_file: ""               # APS YAML (required)
  bearing_topics: [/bearing] # rf_msgs/Bearing topics from the AP-side bearing nodes
  pose_topic: initialpose    # geometry_msgs/PoseWithCovarianceStamped out (frame `map`)
  status_topic: ~/status     # std_msgs/String: "ok" / "lost" / "waiting"
  frame_id: map
  publish_period_s: 0.2      # how often a fix is computed and published
