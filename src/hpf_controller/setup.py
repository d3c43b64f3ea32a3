"""ament_python package hpf_controller: Vehicle models, the hyper-state control law, fixed-wing simulator, controller/simulator/MAVLink nodes."""

import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "hpf_controller"


def _tree(folder):
    """data_files entries installing every file under folder into share/<pkg>/folder."""
    entries = {}
    for path in glob(os.path.join(folder, "**", "*"), recursive=True):
        if os.path.isfile(path):
            entries.setdefault(os.path.join("share", PACKAGE, os.path.dirname(path)), []).append(path)
    return sorted(entries.items())


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        *_tree("config"),
        *_tree("launch"),
    ],
    package_data={PACKAGE: ["data/*"]},
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="hpf-nav developers",
    maintainer_email="dev@hpf-nav.invalid",
    description="Vehicle models, the hyper-state control law, fixed-wing simulator, controller/simulator/MAVLink nodes.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            'controller_node = hpf_controller.controller_node:main',
            'simulator_node = hpf_controller.simulator_node:main',
            'mavlink_bridge_node = hpf_controller.mavlink_bridge_node:main',
        ],
    },
)
