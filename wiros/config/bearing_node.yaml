# wiros bearing_node parameters (ROS 2 params-file format). Every parameter, with its default.
#   ros2 run wiros_bearing bearing_node --ros-args --params-file bearing_node.yaml
#   python -m wiros.ros.bearing_node --ros-args -r __ns:=/router1 --params-file bearing_node.yaml   # one node per receiver
# Types are fixed by the defaults: write floats with a decimal point (window_s: 2.0, not 2).
# Invalid values: the node logs why and exits with status 2.
# Subscribes csi (rf_msgs/Wifi). Publishes bearing (rf_msgs/Bearing), bearing_estimate (rf_msgs/BearingEstimate),
# bearing_marker (visualization_msgs/Marker), profile/image + profile/info (sensor_msgs/Image rgb8 + rf_msgs/Profile:
# rows = range bins, columns = angle bins), channel/image + channel/info (magnitude then phase bands per chain pair,
# columns = subcarriers) and status (rf_msgs/CsiStatus per (rx_id, chan, bw): frames in, bearings out, drops by
# reason, rate, calibration_loaded; message = missing-calibration warning). All stamps are the Wifi header's.
/**:
  ros__parameters:
    array: "rtac86u_ula"                    # receive array: preset name (rtac86u_ula, square_0019) or array YAML path
    algorithm: "full_svd"                   # estimator: one of aoa_only, aod, fft, full_svd, music, rx_svd, spotfi
    calibration: ""                         # calibration file(s)/directory(ies), separated by ':' or ',' ('' = none, uncalibrated)
    require_calibration: false              # drop frames whose (rx_id, chan, bw) has no calibration
    tx_array: ""                            # transmitter array (preset or YAML) for AoD of MIMO transmitters ('' = no AoD)
    rssi_threshold_dbm: -65.0               # drop frames below this RSSI, dBm (frames without RSSI are kept)
    window: 10                              # frames per transmitter window (1 for a fast-turning robot)
    window_s: 2.0                           # maximum age of a frame in the window, s
    max_transmitters: 256                   # transmitter windows kept (least recently heard evicted)
    ttl_s: 30.0                             # forget a transmitter after this long without frames, s
    n_theta: 181                            # angle grid points
    range_min_m: -20.0                      # first relative path length of the range grid, m
    range_max_m: 60.0                       # last relative path length of the range grid, m
    n_range: 100                            # range grid points
    frame_id: ""                            # frame_id of published messages ('' = the Wifi header's frame_id)
    publish_profile: true                   # publish profile/image + profile/info
    publish_channel: true                   # publish channel/image + channel/info (magnitude/phase)
    profile_period_s: 0.5                   # minimum time between images of one transmitter, s
    profile_dynamic_range_db: 30.0          # dB below the peak shown in profile images
    publish_marker: true                    # publish bearing_marker arrows
    marker_length_m: 1.0                    # arrow length, m
    status_period_s: 1.0                    # period of the status topic, s
    queue_depth: 10                         # depth of the csi subscription queue
    sigma_floor_deg: -1.0                   # multipath sigma floor added in quadrature, deg (< 0: per bandwidth, 13 at 20 MHz from real rooms; the simulator's scenes need about 6)
