"""wiros: WiFi sensing and localization for ROS 2 robots.

Layers (data flows down, nothing imports upward):

- :mod:`wiros.convention`  the one angle convention, stated and implemented once
- :mod:`wiros.arrays`      antenna array geometries (ULA, square, single) in CSI chain order
- :mod:`wiros.csi`         nexmon datagrams -> frames; pcap / bag / UDP sources; router control
- :mod:`wiros.sim`         channel simulator and virtual router (the embedded default)
- :mod:`wiros.bearing`     preprocessing, calibration, AoA/AoD estimators
- :mod:`wiros.factors`     GTSAM bearing factors
- ``apps/``                kidnapped (localizer), slam (iSAM2 back end), iot_mapping

None of these import rclpy or :mod:`wiros.ros`; the ROS layer is :mod:`wiros.ros` (the csi and bearing nodes,
message conversion, the node runtime) and the apps' ``node.py`` modules, thin adapters around the same functions
(enforced by tests/test_import_layers.py).
"""

__version__ = "0.1.0"
