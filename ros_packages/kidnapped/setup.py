"""ROS 2 package ``kidnapped`` (ament_python): the ``localizer`` executable, ``ros2 run kidnapped localizer``.

Installs only the executable (under lib/kidnapped/), the manifest and the ament index marker; the code it runs
(``kidnapped.node:main``) is installed by the ``wiros`` package (ros_packages/wiros).
"""

from setuptools import setup

PACKAGE = "kidnapped"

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
    entry_points={"console_scripts": ["localizer = kidnapped.node:main"]},
)
