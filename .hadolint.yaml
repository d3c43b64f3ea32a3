# apt packages come from the ROS image's pinned Ubuntu snapshot; pinning each apt version
# would break on every snapshot refresh. Python packages ARE pinned (requirements-ros.txt).
ignored:
  - DL3008
failure-threshold: warning
