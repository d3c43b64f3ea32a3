"""ament_python package hpf_common: the types every hpf-nav package shares, and the small ROS layer of its nodes."""

from setuptools import find_packages, setup

PACKAGE = "hpf_common"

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
    maintainer="hpf-nav developers",
    maintainer_email="dev@hpf-nav.invalid",
    description="The types every hpf-nav package shares (grid, drift template, forecast, workspace, guidance "
                "field, wind profiles, liveness) and the small ROS layer of its nodes (running a node, QoS per topic, "
                "parameters, status).",
    license="Apache-2.0",
)
