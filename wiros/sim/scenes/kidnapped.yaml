name: kidnapped
description: Four APs (square arrays) in the corners of a 5 x 10 m room; the robot (square array) drives a loop.
defaults: {channel: 36, bw_mhz: 80, tx_power_dbm: 20}
walls:
  - {polygon: [[0, 0], [5, 0], [5, 10], [0, 10]], reflection: -0.5}
aps:
  - {id: ap1, mac: "02:00:00:00:01:01", position: [0.3, 0.3], yaw_deg: 45, array: square_0019, rate_hz: 20}
  - {id: ap2, mac: "02:00:00:00:01:02", position: [4.7, 0.3], yaw_deg: 135, array: square_0019, rate_hz: 20}
  - {id: ap3, mac: "02:00:00:00:01:03", position: [4.7, 9.7], yaw_deg: -135, array: square_0019, rate_hz: 20}
  - {id: ap4, mac: "02:00:00:00:01:04", position: [0.3, 9.7], yaw_deg: -45, array: square_0019, rate_hz: 20}
robots:
  - id: robot
    mac: "02:00:00:00:00:01"
    array: square_0019
    rx_id: 127.0.0.2
    rate_hz: 10
    trajectory: {type: waypoints, points: [[1.2, 1.5], [3.8, 1.5], [3.8, 8.5], [1.2, 8.5]], speed_mps: 0.5,
                 loop: true}
capture: {receivers: [robot, ap1, ap2, ap3, ap4]}
