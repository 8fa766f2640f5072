"""ament_python package wtp_reactive; also installable with `pip install -e`."""

from setuptools import find_packages, setup

PACKAGE = "wtp_reactive"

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
    description="Ensemble of behaviour-cloned networks whose disagreement is the reactive uncertainty score.",
    license="MIT",
    entry_points={"console_scripts": ["reactive_node = wtp_reactive.reactive_node:main"]},
)
