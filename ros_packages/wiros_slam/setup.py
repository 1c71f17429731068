"""ROS 2 package ``wiros_slam`` (ament_python): the ``slam_node`` executable, ``ros2 run wiros_slam slam_node``.

Installs only the executable (under lib/wiros_slam/), the manifest and the ament index marker; the code it runs
(``wiros_slam.node:main``) is installed by the ``wiros`` package (ros_packages/wiros).
"""

from setuptools import setup

PACKAGE = "wiros_slam"

setup(
    name=PACKAGE,
    version="0.1.0",
    license="Apache-2.0",
    packages=[],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
    ],
    zip_safe=True,
    entry_points={"console_scripts": ["slam_node = wiros_slam.node:main"]},
)
