"""ROS 2 package ``wiros_sim`` (ament_python): the ``virtual_router`` executable, ``ros2 run wiros_sim virtual_router``.

Installs only the executable (under lib/wiros_sim/), the manifest and the ament index marker; the code it runs
(``wiros.sim.router:main``) is installed by the ``wiros`` package (ros_packages/wiros).
"""

from setuptools import setup

PACKAGE = "wiros_sim"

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
    entry_points={"console_scripts": ["virtual_router = wiros.sim.router:main"]},
)
