<?xml version="1.0" encoding="UTF-8"?>
<!--
  A managed (lifecycle) node, as sros2's common/lifecycle_node.xml template: what every node needs,
  plus serving its own lifecycle services and publishing its transitions. Only the mission's enclave
  may call these services (policy.xml).
-->
<profile xmlns:xi="http://www.w3.org/2001/XInclude">
  <xi:include href="node.xml" xpointer="xpointer(/profile/*)"/>
  <services reply="ALLOW">
    <service>~/change_state</service>
    <service>~/get_available_states</service>
    <service>~/get_available_transitions</service>
    <service>~/get_state</service>
    <service>~/get_transition_graph</service>
  </services>
  <topics publish="ALLOW">
    <topic>~/transition_event</topic>
  </topics>
</profile>
