name: demo_office
description: >
  The demo's office floor: a 3 m wide corridor around a 17 x 9 m block of rooms (corridor centre line 64 m), six
  APs in the rooms on both sides of it (3.5-4.5 m from the centre line, one channel each) and a robot driving the
  loop at 1 m/s, so one loop takes about a minute. The robot beacons on 36; the AP routers are tuned to it.
defaults: {channel: 36, bw_mhz: 20, tx_power_dbm: 20}
walls:
  - {polygon: [[0, 0], [23, 0], [23, 15], [0, 15]], reflection: -0.4, attenuation_db: 10}
  - {polygon: [[3, 3], [20, 3], [20, 12], [3, 12]], reflection: -0.4, attenuation_db: 10}
aps:
  - {id: ap1, mac: "02:00:00:00:01:01", position: [5.0, 6.0], yaw_deg: 90, array: square_0019, channel: 36, rate_hz: 10}
  - {id: ap2, mac: "02:00:00:00:01:02", position: [15.0, -3.0], yaw_deg: 90, array: square_0019, channel: 52, rate_hz: 10}
  - {id: ap3, mac: "02:00:00:00:01:03", position: [25.5, 8.0], yaw_deg: 180, array: square_0019, channel: 100, rate_hz: 10}
  - {id: ap4, mac: "02:00:00:00:01:04", position: [16.0, 9.5], yaw_deg: -90, array: square_0019, channel: 116, rate_hz: 10}
  - {id: ap5, mac: "02:00:00:00:01:05", position: [8.0, 17.5], yaw_deg: -90, array: square_0019, channel: 132, rate_hz: 10}
  - {id: ap6, mac: "02:00:00:00:01:06", position: [-3.0, 10.0], yaw_deg: 0, array: square_0019, channel: 149, rate_hz: 10}
robots:
  - id: robot
    mac: "02:00:00:00:00:01"
    array: square_0019
    rx_id: 127.0.0.2
    rate_hz: 20
    trajectory: {type: waypoints, points: [[1.5, 1.5], [21.5, 1.5], [21.5, 13.5], [1.5, 13.5]], speed_mps: 1.0,
                 loop: true}
