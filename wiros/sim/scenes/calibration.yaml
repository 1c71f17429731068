name: calibration
description: >
  Open space. A beaconing transmitter at a known position (the origin); the robot carries an RT-AC86U (ULA) and
  drives a random pattern inside 1.5 m of a point 1.8 m in front of it (3 x 3 m, all within 5 m of the beacon).
defaults: {channel: 36, bw_mhz: 80, tx_power_dbm: 20}
devices:
  - {id: beacon, mac: "02:00:00:00:02:01", position: [0.0, 0.0], yaw_deg: 0, array: single, rate_hz: 50,
     tx_power_dbm: 20, bw_mhz: 80}
robots:
  - id: robot
    mac: "02:00:00:00:00:01"
    array: rtac86u_ula
    rx_id: 127.0.0.2
    trajectory: {type: random, centre: [1.8, 0.0], radius_m: 1.5, speed_mps: 0.3}
capture: {receivers: [robot]}
