<?xml version="1.0" encoding="UTF-8"?>
<!--
  Who may publish, subscribe and serve what in the SROS2 deployment of docker/compose.yaml:
  the one source of every enclave's permissions.xml (docker/sros2/make_keystore.sh renders it with
  dds_policy.py). sros2's policy format (version 0.2.0), so `ros2 security create_permission
  KEYSTORE /planner docker/sros2/policy.xml` on a ROS install reads the same file.

  One enclave (one DDS participant, one certificate) per process. Names are ROS names; the DDS
  topic is rt/NAME for a topic, rq/NAMERequest and rr/NAMEReply for a service. Anything not
  allowed here is denied. The commands that move the vehicle have only these writers:
    goal_pose                 hpf_mission, rviz (a person's 2D Goal Pose)
    hpf/guidance              planner_node
    hpf/heartbeat             planner_node (it vouches for the guidance the controller follows)
    uav/cmd                   controller_node
    uav/controller_heartbeat  controller_node (the simulator's command-loss watch)
  and only hpf_mission may call the managed nodes' NODE/change_state (start, stop, reconfigure them).
  The topics are those of the design's topic table (DESIGN.md section 5) as the nodes in src/*/*/*_node.py
  create them; tests/test_sros2_files.py starts those nodes and checks every endpoint against
  the rendered permissions.
-->
<policy version="0.2.0" xmlns:xi="http://www.w3.org/2001/XInclude">
  <enclaves>
    <enclave path="/map">
      <profiles>
        <profile ns="/" node="map_node">
          <xi:include href="common/lifecycle_node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>map</topic>
            <!-- terrain_filename: the 3-D voxels (issue 22) -->
            <topic>map_3d</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/map</service>
          </services>
        </profile>
      </profiles>
    </enclave>

    <enclave path="/forecast">
      <profiles>
        <profile ns="/" node="forecast_node">
          <xi:include href="common/lifecycle_node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>drift/templates</topic>
            <topic>drift/status</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>map</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>

    <enclave path="/planner">
      <profiles>
        <profile ns="/" node="planner_node">
          <xi:include href="common/lifecycle_node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>hpf/guidance</topic>
            <topic>hpf/path</topic>
            <topic>hpf/breakaway_points</topic>
            <topic>hpf/status</topic>
            <topic>hpf/markers</topic>
            <topic>hpf/heartbeat</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>map</topic>
            <!-- dimensions 3 -->
            <topic>map_3d</topic>
            <topic>drift/templates</topic>
            <topic>goal_pose</topic>
            <topic>uav/odom</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>

    <enclave path="/controller">
      <profiles>
        <profile ns="/" node="controller_node">
          <xi:include href="common/lifecycle_node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>uav/cmd</topic>
            <topic>uav/controller_status</topic>
            <topic>uav/controller_heartbeat</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>hpf/guidance</topic>
            <topic>hpf/heartbeat</topic>
            <!-- the planner's lockstep acknowledgements -->
            <topic>hpf/status</topic>
            <topic>uav/odom</topic>
            <topic>drift/templates</topic>
            <topic>map</topic>
            <!-- the 3-D map: the failsafe loiter's fence without a 2-D map -->
            <topic>map_3d</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>

    <enclave path="/simulator">
      <profiles>
        <profile ns="/" node="simulator_node">
          <xi:include href="common/lifecycle_node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>uav/odom</topic>
            <topic>uav/trajectory</topic>
            <topic>uav/sim_status</topic>
            <!-- the only clock of the graph (use_sim_time) -->
            <topic>/clock</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>uav/cmd</topic>
            <topic>uav/controller_heartbeat</topic>
            <topic>drift/templates</topic>
            <topic>map</topic>
            <!-- the 3-D map: ground and obstacle events over the terrain -->
            <topic>map_3d</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>

    <enclave path="/mavlink_bridge">
      <profiles>
        <!-- both modes: gcs (the bridge shows the simulated vehicle to a ground station) and
             offboard (the bridge is the companion computer; the autopilot's state is uav/odom) -->
        <profile ns="/" node="mavlink_bridge_node">
          <xi:include href="common/lifecycle_node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>mavlink/status</topic>
            <topic>uav/odom</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>uav/cmd</topic>
            <topic>uav/odom</topic>
          </topics>
          <services reply="ALLOW">
            <service>mavlink/arm</service>
            <service>mavlink/set_offboard</service>
          </services>
        </profile>
      </profiles>
    </enclave>

    <enclave path="/mission">
      <profiles>
        <!-- hpf-mission attach: sends the goal and records every topic of the graph -->
        <profile ns="/" node="hpf_mission">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>goal_pose</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/*</topic>
          </topics>
          <!-- it drives the managed nodes' transitions: the only enclave that may -->
          <services request="ALLOW">
            <service>/map_node/change_state</service>
            <service>/map_node/get_state</service>
            <service>/forecast_node/change_state</service>
            <service>/forecast_node/get_state</service>
            <service>/planner_node/change_state</service>
            <service>/planner_node/get_state</service>
            <service>/controller_node/change_state</service>
            <service>/controller_node/get_state</service>
            <service>/simulator_node/change_state</service>
            <service>/simulator_node/get_state</service>
            <service>/simulator_node/set_parameters</service>
            <service>/mavlink_bridge_node/change_state</service>
            <service>/mavlink_bridge_node/get_state</service>
          </services>
        </profile>
      </profiles>
    </enclave>

    <enclave path="/rviz">
      <profiles>
        <!-- an operator's rviz2 (ROS_SECURITY_ENCLAVE_OVERRIDE=/rviz): the displays of the plan and
             the flight, and the tools' topics (2D Goal Pose, 2D Pose Estimate, Publish Point) -->
        <profile ns="/" node="rviz">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics publish="ALLOW">
            <topic>goal_pose</topic>
            <topic>initialpose</topic>
            <topic>clicked_point</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>map</topic>
            <topic>drift/templates</topic>
            <topic>hpf/guidance</topic>
            <topic>hpf/path</topic>
            <topic>hpf/breakaway_points</topic>
            <topic>hpf/markers</topic>
            <topic>hpf/status</topic>
            <topic>uav/odom</topic>
            <topic>uav/trajectory</topic>
            <topic>/tf</topic>
            <topic>/tf_static</topic>
          </topics>
        </profile>
        <!-- the node tf2_ros starts inside rviz2 for its transform listener -->
        <profile ns="/" node="transform_listener_impl_*">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics subscribe="ALLOW">
            <topic>/tf</topic>
            <topic>/tf_static</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
