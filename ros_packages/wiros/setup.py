"""ROS 2 package ``wiros`` (ament_python): installs the wiros Python code and the ``wiros`` command line.

The Python packages, their directories and package data are read from the repository's pyproject.toml, the one
source of truth (``pip install -e .`` installs the same code into a venv). ``wiros``, ``apps`` and ``launch`` here
are symlinks to the repository's directories, so that ``colcon build --symlink-install`` works too. The node
executables are installed by the other packages under ros_packages/ (``ros2 run kidnapped localizer``, ...).
"""

import tomllib
from glob import glob
from pathlib import Path

from setuptools import setup

PACKAGE = "wiros"
REPO = Path(__file__).resolve().parents[2]
project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
tool = project["tool"]["setuptools"]

setup(
    name=PACKAGE,
    version=project["project"]["version"],
    description=project["project"]["description"],
    license="Apache-2.0",
    packages=tool["packages"],
    package_dir=tool.get("package-dir", {}),
    package_data=tool.get("package-data", {}),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
        (f"share/{PACKAGE}/config", sorted(glob("wiros/config/*.yaml"))),
    ],
    zip_safe=False,
    entry_points={"console_scripts": [f"wiros = {project['project']['scripts']['wiros']}"]},
)
