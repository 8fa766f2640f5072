"""ament_python package wtp_meta; also installable with `pip install -e`."""

from setuptools import find_packages, setup

PACKAGE = "wtp_meta"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/launch", ["launch/wtp.launch.yaml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="wtp developers",
    maintainer_email="wtp-dev@example.com",
    description="Meta-MDP gym bridge, the meta-arbiter, and episode recording and replay.",
    license="MIT",
    entry_points={
        "console_scripts": [
            "arbiter_node = wtp_meta.arbiter_node:main",
            "bringup = wtp_meta.bringup.command:main",
            "replay = wtp_meta.replay.check:main",
        ]
    },
)
