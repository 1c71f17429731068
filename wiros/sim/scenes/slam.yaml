name: slam
description: >
  An office loop: a 3 m wide corridor around a 54 x 37 m block (centre line about 194 m), six APs along it on
  different channels. The robot beacons on 36/80; the AP routers are tuned to it for AP-side bearings.
defaults: {channel: 36, bw_mhz: 80, tx_power_dbm: 20}
walls:
  - {polygon: [[0, 0], [60, 0], [60, 43], [0, 43]], reflection: -0.4, attenuation_db: 10}
  - {polygon: [[3, 3], [57, 3], [57, 40], [3, 40]], reflection: -0.4, attenuation_db: 10}
aps:
  - {id: ap1, mac: "02:00:00:00:01:01", position: [15, 2.8], yaw_deg: 90, array: square_0019, channel: 36, rate_hz: 10}
  - {id: ap2, mac: "02:00:00:00:01:02", position: [45, 0.2], yaw_deg: 90, array: square_0019, channel: 52, rate_hz: 10}
  - {id: ap3, mac: "02:00:00:00:01:03", position: [59.8, 21], yaw_deg: 180, array: square_0019, channel: 100, rate_hz: 10}
  - {id: ap4, mac: "02:00:00:00:01:04", position: [40, 42.8], yaw_deg: -90, array: square_0019, channel: 116, rate_hz: 10}
  - {id: ap5, mac: "02:00:00:00:01:05", position: [12, 40.2], yaw_deg: -90, array: square_0019, channel: 132, rate_hz: 10}
  - {id: ap6, mac: "02:00:00:00:01:06", position: [0.2, 20], yaw_deg: 0, array: square_0019, channel: 149, rate_hz: 10}
robots:
  - id: robot
    mac: "02:00:00:00:00:01"
    array: square_0019
    rx_id: 127.0.0.2
    rate_hz: 20
    trajectory: {type: waypoints, points: [[1.5, 1.5], [58.5, 1.5], [58.5, 41.5], [1.5, 41.5]], speed_mps: 1.0,
                 loop: true}
capture:
  receivers: [robot, ap1, ap2, ap3, ap4, ap5, ap6]
  tuning:
    ap1: {channel: 36, bw_mhz: 80}
    ap2: {channel: 36, bw_mhz: 80}
    ap3: {channel: 36, bw_mhz: 80}
    ap4: {channel: 36, bw_mhz: 80}
    ap5: {channel: 36, bw_mhz: 80}
    ap6: {channel: 36, bw_mhz: 80}
