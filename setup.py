"""ament_python package definition for bpe_quadrotor_ros."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "bpe_quadrotor_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["flight/*.xml"]},  # the flights' Fast DDS profile (flight/launch_plan.py)
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/layouts", glob("layouts/*.json") + glob("layouts/*.xml")),
    ],
    install_requires=["setuptools", "numpy", "PyYAML", "pymavlink"],
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="bpe_quadrotor_ros maintainers",
    maintainer_email="maintainers@bpe-quadrotor.org",
    description="Bearing-based leader-follower formation control for PX4 quadrotors.",
    license="BSD-3-Clause",
    entry_points={
        "console_scripts": [
            f"follower = {PACKAGE}.nodes.follower:main",
            f"leader = {PACKAGE}.nodes.leader:main",
            f"mock_vehicle = {PACKAGE}.mock.vehicle_node:main",
            f"mock_fleet = {PACKAGE}.mock.fleet_node:main",
            f"formation = {PACKAGE}.nodes.formation:main",
            f"simulate = {PACKAGE}.analysis.simulate:main",
            f"fly = {PACKAGE}.flight.fly_cli:main",
            f"preflight = {PACKAGE}.nodes.preflight:main",
        ],
    },
)
