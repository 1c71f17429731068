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
node:
  robot_id: ""               # rx_id of the robot's receiver (required)
  bearing_topic: /bearing    # rf_msgs/Bearing from the robot-side bearing node
  pose_topic: /pose          # geometry_msgs/PoseStamped (SLAM output or localization)
  marker_topic: ~/devices    # visualization_msgs/MarkerArray out
  frame_id: map
  update_period_s: 2.0       # re-triangulate all devices this often
