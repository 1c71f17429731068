"""ROS 2 launch file of the wiros demo graph, for users with a full ROS 2 install (``ros2 launch``).

Describes the same graph as ``wiros demo`` / the generated ``out/<scenario>/launch.yaml`` (run here with
``wiros launch``): one CSI node + bearing node per router, the SLAM back end and the kidnapped localizer.
Virtual routers are plain processes; on real hardware drop them and point ``router_host`` at the routers.

    ros2 launch launch/wiros_demo.launch.py aps:=ap1,ap2,ap3 config_dir:=$(python -c "import wiros,os;print(os.path.dirname(wiros.__file__))")/config
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

# (ROS package, executable) pairs, as registered by tools/register_ament.py
CSI = ("wiros_csi", "csi_node")
BEARING = ("wiros_bearing", "bearing_node")
SLAM = ("wiros_slam", "slam_node")
LOCALIZER = ("kidnapped", "localizer")
IOT = ("iot_mapping", "iot_mapper")


def _graph(context, *args, **kwargs):
    aps = [a for a in LaunchConfiguration("aps").perform(context).split(",") if a]
    robot = LaunchConfiguration("robot").perform(context)
    cfg = LaunchConfiguration("config_dir").perform(context)
    aps_file = LaunchConfiguration("aps_file").perform(context)
    nodes = []
    for i, rid in enumerate([*aps, robot]):
        nodes.append(Node(package=CSI[0], executable=CSI[1], namespace=rid, name="wiros_csi_node",
                          parameters=[f"{cfg}/csi_node.yaml", {"udp_port": 5500 + i}], output="screen"))
        nodes.append(Node(package=BEARING[0], executable=BEARING[1], namespace=rid, name="wiros_bearing_node",
                          parameters=[f"{cfg}/bearing_node.yaml"], remappings=[("status", "bearing_status")],
                          output="screen"))
    nodes.append(Node(package=SLAM[0], executable=SLAM[1], name="slam_node",
                      parameters=[{"config_file": f"{cfg}/slam_node.yaml", "node.aps_file": aps_file,
                                   "node.bearing_topics": [f"/{r}/bearing_estimate" for r in [robot, *aps]]}],
                      output="screen"))
    nodes.append(Node(package=LOCALIZER[0], executable=LOCALIZER[1], name="localizer",
                      parameters=[{"node.aps_file": aps_file,
                                   "node.bearing_topics": [f"/{a}/bearing" for a in aps]}], output="screen"))
    return nodes


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("aps", default_value="ap1,ap2,ap3", description="AP router namespaces"),
        DeclareLaunchArgument("robot", default_value="robot", description="the robot router's namespace"),
        DeclareLaunchArgument("config_dir", default_value="wiros/config", description="wiros/config directory"),
        DeclareLaunchArgument("aps_file", default_value="aps.yaml", description="APS YAML (ids, MACs, positions)"),
        OpaqueFunction(function=_graph),
    ])
