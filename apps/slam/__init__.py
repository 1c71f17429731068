"""wiros SLAM: a P2SLAM-style iSAM2 back end (odometry + robot-side and AP-side WiFi bearings), ROS-free.

Public API::

    from wiros_slam import SlamBackend, SlamConfig, ApSpec, read_odom_csv, read_aps_yaml, write_aps_yaml

The ``wiros slam`` CLI and the ``slam_node`` ROS 2 node are thin drivers of :class:`SlamBackend`.
"""

from .backend import SlamBackend
from .config import ApSpec, SlamConfig
from .io import read_aps_yaml, read_odom_csv, write_aps_yaml, write_traj_csv

__all__ = ["ApSpec", "SlamBackend", "SlamConfig", "read_aps_yaml", "read_odom_csv", "write_aps_yaml",
           "write_traj_csv"]
