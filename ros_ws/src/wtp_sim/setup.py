"""ament_python package wtp_sim; also installable with `pip install -e`."""

from setuptools import find_packages, setup

PACKAGE = "wtp_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="wtp developers",
    maintainer_email="wtp-dev@example.com",
    description="Environments (Box Push, DoorKey, Maze, ...), seeded task sets and exact world models for the planner.",
    license="MIT",
    entry_points={"console_scripts": ["sim_node = wtp_sim.sim_node:main"]},
)
