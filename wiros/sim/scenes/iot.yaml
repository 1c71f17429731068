name: iot
description: Three single-antenna IoT devices in a 10 x 5 m room; the robot (square array) drives through it.
defaults: {channel: 36, bw_mhz: 80}
walls:
  - {polygon: [[0, 0], [10, 0], [10, 5], [0, 5]], reflection: -0.5}
obstacles:
  - {from: [6, 2], to: [6, 3.5], attenuation_db: 12}
devices:
  - {id: plug, mac: "02:00:00:00:02:01", position: [1.0, 4.2], rate_hz: 10, tx_power_dbm: 15, bw_mhz: 80}
  - {id: camera, mac: "02:00:00:00:02:02", position: [8.5, 4.0], rate_hz: 10, tx_power_dbm: 15, bw_mhz: 80}
  - {id: thermostat, mac: "02:00:00:00:02:03", position: [7.5, 0.8], rate_hz: 10, tx_power_dbm: 15, bw_mhz: 80}
robots:
  - id: robot
    mac: "02:00:00:00:00:01"
    array: square_0019
    rx_id: 127.0.0.2
    trajectory: {type: waypoints, points: [[1, 1], [9, 1], [9, 2.5], [1, 2.5], [1, 4], [9, 4]], speed_mps: 0.5,
                 loop: true}
capture: {receivers: [robot]}
