<?xml version="1.0" encoding="UTF-8"?>
<!--
  What every rclpy node of ROS 2 Jazzy needs for itself, as sros2's common/node.xml template
  (logging, time, parameters), plus the type description service every Jazzy node serves
  (type_description_interfaces/srv/GetTypeDescription).
  "~/" names are the including profile's node: a node serves its own parameters, nobody else's.
-->
<profile>
  <topics publish="ALLOW">
    <topic>/rosout</topic>
  </topics>
  <topics subscribe="ALLOW">
    <topic>/clock</topic>
  </topics>
  <topics publish="ALLOW" subscribe="ALLOW">
    <topic>/parameter_events</topic>
  </topics>
  <services reply="ALLOW" request="ALLOW">
    <service>~/describe_parameters</service>
    <service>~/get_parameter_types</service>
    <service>~/get_parameters</service>
    <service>~/list_parameters</service>
    <service>~/set_parameters</service>
    <service>~/set_parameters_atomically</service>
  </services>
  <services reply="ALLOW">
    <service>~/get_type_description</service>
  </services>
</profile>
