"""pip-installable numerical core and `march` command (no ROS needed).

The ROS 2 package (interfaces, nodes, launch files) is built from package.xml +
CMakeLists.txt (`scripts/setup.sh`, or colcon in a ROS workspace); this file
lets `pip install .` give the offline tool on any Python 3.11 with the pinned
requirements. Node modules are included but import rclpy only when started.
"""
import xml.etree.ElementTree as ET
from pathlib import Path

from setuptools import find_packages, setup

# The version lives in package.xml (ROS reads it there); march_ros/__init__.py matches it
# (`make lint` checks both).
VERSION = ET.parse(Path(__file__).resolve().parent / "package.xml").getroot().findtext("version").strip()

setup(
    name="march_ros",
    version=VERSION,
    description="HJ Boundary March: certified control barrier functions, and a CBF-QP filter",
    packages=find_packages(include=["march_ros", "march_ros.*"]),
    python_requires=">=3.11",
    install_requires=["numpy", "scipy", "osqp", "qpsolvers", "tqdm", "matplotlib", "PyYAML", "numba"],
    entry_points={"console_scripts": ["march = march_ros.cli:main"]},
    license="Apache-2.0",
)
