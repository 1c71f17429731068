# IoT device mapper (apps/iot_mapping): `wiros iot-map` and the `iot_mapper` ROS node.
mapper:                      # maps 1:1 onto iot_mapping.mapper.MapperConfig
  min_bearings: 5            # fewer bearings -> unresolved
  min_parallax_deg: 15.0     # rays spanning less than this (seen from the device) -> unresolved
  min_inlier_fraction: 0.5   # fewer rays within 3 sigma of the estimate -> unresolved
  max_sigma_m: 1.5           # largest covariance axis above this -> unresolved
  robust: cauchy             # robust kernel on bearing residuals (cauchy | huber | none)
  robust_k: 1.5              # kernel constant, in sigmas
  sigma_floor_deg: 2.0       # lower bound on a bearing's sigma
  max_starts: 12             # multi-start: ray-pair intersections tried
  array_yaw_offset_deg: 0.0  # robot array yaw relative to the body +x
  # Real bearing errors are biased per link and correlated over metres of travel (issue #15); the fix and its
  # covariance account for both. The defaults follow the real WiROS recording (bench/RESULTS.md, "Real
  # bearing-error model": per-AP offsets of ~6 deg, a slow error part correlated over ~3.3 m beside a fast one).
  link_bias_sigma_deg: 6.0   # prior 1-sigma of a link's constant AoA offset, estimated per device and marginalised
                             #   into the covariance; 0 = links are calibrated (no offset state)
  error_corr_length_m: 3.0   # distance travelled over which the slowly varying part of a bearing error persists
  error_corr_fraction: 0.5   # share of the bearing-error variance in that slow part (0 = independent errors)
  pose_sigma_m: 0.1          # robot position uncertainty: a bearing r metres from the device is worth <= this / r rad
  max_bearing_sigma_deg: 30.0  # bearings scattering more than this (learnt 1-sigma, after the offset) -> unresolved
node:                        # ROS-only parameters of the `iot_mapper` node (apps/iot_mapping/node.py)
  robot_id: ""               # rx_id of the robot's receiver (required); other receivers' bearings are dropped
  bearing_topic: /bearing_estimate   # rf_msgs/BearingEstimate from the robot-side bearing node
  pose_topic: /pose          # robot pose in the map frame (SLAM output or localization)
  pose_type: pose_cov        # pose_cov = geometry_msgs/PoseWithCovarianceStamped | odometry = nav_msgs/Odometry
  marker_topic: ~/devices    # visualization_msgs/MarkerArray out: spheres, 2-sigma ellipses, MAC labels
  frame_id: map              # frame of the markers
  update_period_s: 2.0       # re-triangulate all devices and publish this often (s)
  max_bearings: 200000       # bearing buffer cap (oldest 10 % dropped beyond it)
