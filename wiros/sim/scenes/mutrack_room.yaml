name: mutrack_room
description: >-
  The muTrack campaign room (5.35 x 7.25 m, origin at the room centre): three RT-AC86U routers on the walls
  (AP2 east, AP3 west, AP5 south) hearing a phone at the campaign's 16 surveyed development points (one static
  single-antenna device per point), 2.4 GHz channel 6, 20 MHz. Compared with the real captures by
  bench/bench_sim_vs_real.py.
# Notes
# - Geometry from the campaign README (../shared/data/mutrack_campaign/README.md): AP2 (+2.675, 0) yaw 180, AP3 (-2.675, 0) yaw 0,
#   AP5 (0, -3.625) yaw 90 (yaw = broadside). The routers here sit 0.05 m inside their wall (a router on a wall is
#   not inside it, and a receiver exactly on a reflecting segment makes the image-source bounce degenerate).
# - Walls: -0.5 (the scene format's default amplitude coefficient; plasterboard/brick at 2.4 GHz is ~0.3-0.7).
#   The furniture of the real room is unknown and not modelled here; bench/bench_sim_vs_real.py adds scatterers.
# - Array: the campaign's array is a 3-core (cores 0, 1, 3) lambda/2 ULA at 2.437 GHz, 0.061509 m spacing:
#   positions_m [[0, 0.061509], [0, 0], [0, -0.061509]], chains [0, 1, 3]. A scene's 'array' can only be a preset
#   name or the path of an array YAML (no inline positions), no preset has that geometry, and the engine gives
#   array row m to CSI chain m (it ignores 'chains'). So this file names the closest preset (rtac86u_ula, 4 chains,
#   0.026 m) and bench/bench_sim_vs_real.py replaces it in memory by a 4-row array whose rows 0, 1, 3 are the
#   campaign ULA (row 2 unused, dropped with core mask 0b1011 as on the real routers). `wiros sim mutrack_room`
#   on its own therefore simulates the preset's geometry, not the campaign's.
# - Phones: MACs are per point (the real phone used two randomised MACs, 1-8 and 9-16); 10 frames/s as the real
#   captures (~10 Hz).
defaults: {channel: 6, bw_mhz: 20}
walls:
  - {polygon: [[-2.675, -3.625], [2.675, -3.625], [2.675, 3.625], [-2.675, 3.625]], reflection: -0.5}
aps:
  - {id: AP2, mac: "02:00:00:00:01:02", position: [2.625, 0.0], yaw_deg: 180, array: rtac86u_ula, rx_id: 127.0.1.2}
  - {id: AP3, mac: "02:00:00:00:01:03", position: [-2.625, 0.0], yaw_deg: 0, array: rtac86u_ula, rx_id: 127.0.1.3}
  - {id: AP5, mac: "02:00:00:00:01:05", position: [0.0, -3.575], yaw_deg: 90, array: rtac86u_ula, rx_id: 127.0.1.5}
devices:   # the phone at the 16 surveyed points of truth_dev.csv (trace 1..16), 15 dBm, 10 frames/s
  - {id: p01, mac: "02:00:00:00:02:01", position: [-0.5850, 2.3250], rate_hz: 10, tx_power_dbm: 15}
  - {id: p02, mac: "02:00:00:00:02:02", position: [-0.3050, 2.0250], rate_hz: 10, tx_power_dbm: 15}
  - {id: p03, mac: "02:00:00:00:02:03", position: [0.0350, 1.7750], rate_hz: 10, tx_power_dbm: 15}
  - {id: p04, mac: "02:00:00:00:02:04", position: [0.3550, 1.4550], rate_hz: 10, tx_power_dbm: 15}
  - {id: p05, mac: "02:00:00:00:02:05", position: [0.6550, 1.1750], rate_hz: 10, tx_power_dbm: 15}
  - {id: p06, mac: "02:00:00:00:02:06", position: [0.9550, 0.8750], rate_hz: 10, tx_power_dbm: 15}
  - {id: p07, mac: "02:00:00:00:02:07", position: [1.2550, 0.5450], rate_hz: 10, tx_power_dbm: 15}
  - {id: p08, mac: "02:00:00:00:02:08", position: [1.5750, 0.2350], rate_hz: 10, tx_power_dbm: 15}
  - {id: p09, mac: "02:00:00:00:02:09", position: [1.3750, -0.1650], rate_hz: 10, tx_power_dbm: 15}
  - {id: p10, mac: "02:00:00:00:02:0a", position: [0.9950, -0.3350], rate_hz: 10, tx_power_dbm: 15}
  - {id: p11, mac: "02:00:00:00:02:0b", position: [0.5850, -0.4550], rate_hz: 10, tx_power_dbm: 15}
  - {id: p12, mac: "02:00:00:00:02:0c", position: [0.1650, -0.6050], rate_hz: 10, tx_power_dbm: 15}
  - {id: p13, mac: "02:00:00:00:02:0d", position: [-0.2350, -0.8250], rate_hz: 10, tx_power_dbm: 15}
  - {id: p14, mac: "02:00:00:00:02:0e", position: [-0.6150, -0.8950], rate_hz: 10, tx_power_dbm: 15}
  - {id: p15, mac: "02:00:00:00:02:0f", position: [-0.9150, -1.0450], rate_hz: 10, tx_power_dbm: 15}
  - {id: p16, mac: "02:00:00:00:02:10", position: [-1.1850, -1.2250], rate_hz: 10, tx_power_dbm: 15}
capture: {receivers: [AP2, AP3, AP5]}
