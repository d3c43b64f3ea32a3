# SROS2 (DDS Security) for compose.yaml: every service is an authenticated, encrypted DDS participant with
# an enclave of its own, and may publish only what docker/sros2/policy.xml allows it (only the planner
# writes hpf/guidance, only the controller uav/cmd, only the mission or an operator's RViz goal_pose).
#
#   docker/sros2/make_keystore.sh                       # once, on a trusted machine (openssl, python3)
#   docker compose -f docker/compose.yaml -f docker/compose.sros2.yaml up
#
# Each service mounts its own enclave folder and nothing else (no other enclave's key, no CA key); on
# several hosts, copy a host only the docker/sros2/keystore/enclaves/<name> folders of its services.
# The keystore names one domain: make it with the ROS_DOMAIN_ID this file runs with (default 42).
# rcl reads the enclave from ROS_SECURITY_ENCLAVE_OVERRIDE (there is no ROS_SECURITY_ENCLAVE variable).
# An operator's rviz2 joins with ROS_SECURITY_ENCLAVE_OVERRIDE=/rviz and the enclaves/rviz folder.
#
# Enforced only by the image's Fast DDS (ROS Jazzy from the official image, built with the security
# plugins). The PyPI wheels in this repo's .venv are built without them: there a node with
# ROS_SECURITY_ENABLE=true fails to start ("This Fast DDS version doesn't have the security
# libraries"), and without it nothing is authenticated or checked. See docs/security.md.
x-sros2: &sros2
  ROS_SECURITY_KEYSTORE: /keystore
  ROS_SECURITY_ENABLE: "true"
  ROS_SECURITY_STRATEGY: Enforce

services:
  map:
    environment:
      <<: *sros2
      ROS_SECURITY_ENCLAVE_OVERRIDE: /map
    volumes:
      - ./sros2/keystore/enclaves/map:/keystore/enclaves/map:ro
  forecast:
    environment:
      <<: *sros2
      ROS_SECURITY_ENCLAVE_OVERRIDE: /forecast
    volumes:
      - ./sros2/keystore/enclaves/forecast:/keystore/enclaves/forecast:ro
  planner:
    environment:
      <<: *sros2
      ROS_SECURITY_ENCLAVE_OVERRIDE: /planner
    volumes:
      - ./sros2/keystore/enclaves/planner:/keystore/enclaves/planner:ro
  controller:
    environment:
      <<: *sros2
      ROS_SECURITY_ENCLAVE_OVERRIDE: /controller
    volumes:
      - ./sros2/keystore/enclaves/controller:/keystore/enclaves/controller:ro
  simulator:
    environment:
      <<: *sros2
      ROS_SECURITY_ENCLAVE_OVERRIDE: /simulator
    volumes:
      - ./sros2/keystore/enclaves/simulator:/keystore/enclaves/simulator:ro
  mavlink:
    environment:
      <<: *sros2
      ROS_SECURITY_ENCLAVE_OVERRIDE: /mavlink_bridge
    volumes:
      - ./sros2/keystore/enclaves/mavlink_bridge:/keystore/enclaves/mavlink_bridge:ro
  mission:
    environment:
      <<: *sros2
      ROS_SECURITY_ENCLAVE_OVERRIDE: /mission
    volumes:
      - ./sros2/keystore/enclaves/mission:/keystore/enclaves/mission:ro
