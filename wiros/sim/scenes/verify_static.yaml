name: verify_static
description: >
  Measurement stability (wiros verify, WiROS paper Fig. 5): a static receiver (the robot's RT-AC86U, parked) and a
  static single-antenna transmitter 3 m in front of it in open space, 20 MHz on channel 36, beaconing at a low rate
  so that many simulated minutes generate quickly. The receive chains' phases drift thermally
  (drift_deg_per_hour is the std of each chain's drift rate; the true rates are in truth.yaml offsets).
defaults: {channel: 36, bw_mhz: 20, tx_power_dbm: 20}
impairments: {drift_deg_per_hour: 40.0}
devices:
  - {id: beacon, mac: "02:00:00:00:03:01", position: [3.0, 0.5], yaw_deg: 180, array: single, rate_hz: 2}
robots:
  - id: robot
    mac: "02:00:00:00:00:01"
    array: rtac86u_ula
    rx_id: 127.0.0.2
    trajectory: {type: static, pose: [0.0, 0.0, 0.0]}
capture: {receivers: [robot]}
