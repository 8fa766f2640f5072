"""ament_python package wtp_planner; also installable with `pip install -e`."""

from setuptools import find_packages, setup

PACKAGE = "wtp_planner"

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
    description="Depth-limited A* over a generic search-problem protocol, with the plan horizon as the depth limit.",
    license="MIT",
    entry_points={"console_scripts": ["planner_node = wtp_planner.planner_node:main"]},
)
