"""ROS 2 package ``wiros_csi`` (ament_python): the ``csi_node`` executable, ``ros2 run wiros_csi csi_node``.

Installs only the executable (under lib/wiros_csi/), the manifest and the ament index marker; the code it runs
(``wiros.ros.csi_node:main``) is installed by the ``wiros`` package (ros_packages/wiros).
"""

from setuptools import setup

PACKAGE = "wiros_csi"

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
    entry_points={"console_scripts": ["csi_node = wiros.ros.csi_node:main"]},
)
