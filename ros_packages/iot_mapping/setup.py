"""ROS 2 package ``iot_mapping`` (ament_python): the ``iot_mapper`` executable, ``ros2 run iot_mapping iot_mapper``.

Installs only the executable (under lib/iot_mapping/), the manifest and the ament index marker; the code it runs
(``iot_mapping.node:main``) is installed by the ``wiros`` package (ros_packages/wiros).
"""

from setuptools import setup

PACKAGE = "iot_mapping"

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
    entry_points={"console_scripts": ["iot_mapper = iot_mapping.node:main"]},
)
