name: enterprise
description: >
  A 40 x 3 m corridor with five APs on different channels (beacons at 10 Hz); the robot drives along it and is
  tuned to 36/80 by default (switch channels with Simulator.tune or the virtual router).
defaults: {bw_mhz: 80, tx_power_dbm: 20}
walls:
  - {from: [0, 0], to: [40, 0], reflection: -0.5}
  - {from: [0, 3], to: [40, 3], reflection: -0.5}
aps:
  - {id: ap1, mac: "02:00:00:00:01:01", position: [2, 2.9], yaw_deg: -90, channel: 36, rate_hz: 10, ssid: corp}
  - {id: ap2, mac: "02:00:00:00:01:02", position: [11, 0.1], yaw_deg: 90, channel: 52, rate_hz: 10, ssid: corp}
  - {id: ap3, mac: "02:00:00:00:01:03", position: [20, 2.9], yaw_deg: -90, channel: 100, rate_hz: 10, ssid: corp}
  - {id: ap4, mac: "02:00:00:00:01:04", position: [29, 0.1], yaw_deg: 90, channel: 149, rate_hz: 10, ssid: corp}
  - {id: ap5, mac: "02:00:00:00:01:05", position: [38, 2.9], yaw_deg: -90, channel: 36, rate_hz: 10, ssid: corp}
robots:
  - id: robot
    mac: "02:00:00:00:00:01"
    array: square_0019
    rx_id: 127.0.0.2
    channel: 36
    trajectory: {type: waypoints, points: [[1, 1.5], [39, 1.5]], speed_mps: 0.8, loop: true}
capture: {receivers: [robot]}
