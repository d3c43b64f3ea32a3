# hpf-nav on a ROS 2 Jazzy install: the official image, the workspace built with colcon,
# and hpf-mission on its default scenario as the command.
# The steps are the README's: the pinned Python dependencies, then the packages
# (here built with colcon into ros2_ws/install instead of the .venv editable install).
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# Python tooling of the ROS image's interpreter (python3.12 on Ubuntu 24.04).
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-pip python3-venv python3-colcon-common-extensions \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/hpf-nav
COPY requirements-ros.txt ./
# ROS itself comes from the image; everything else pinned as in requirements.txt.
RUN python3 -m pip install --no-cache-dir --break-system-packages -r requirements-ros.txt

COPY src ./src
COPY ros2_ws ./ros2_ws
WORKDIR /opt/hpf-nav/ros2_ws
RUN . /opt/ros/jazzy/setup.bash && colcon build

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["hpf-mission", "--out", "/tmp/hpf-out"]
