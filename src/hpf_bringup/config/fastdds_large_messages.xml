<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for large grids on one host (docs/planner_node.md, "Large messages"): the default transports
  (shared memory, then UDPv4) with a shared-memory segment sized for the planner's messages.

  Fast DDS's default shared-memory segment is 512 KB. A 512^2 drift template (4.2 MB) or guidance field (5.2 MB)
  travels as ~80 fragments of 64 KB through it, and the writer waits for the reader to free the segment's buffers
  again and again: measured with benchmarks/bench_replan.py at 512^2 (nine re-plans), the transport added a median
  101 ms (78-207) to a re-plan with the default segment, and 17 ms (13-143) with this one.

  Use it for every process of the system (the planner, the controller, the forecast node, a recorder):
      export FASTRTPS_DEFAULT_PROFILES_FILE=src/hpf_bringup/config/fastdds_large_messages.xml
  Cost: a segment of 32 MB per participant (one a process) in /dev/shm, its pages taken as they are used; a
  container's /dev/shm must be large enough (Docker's default of 64 MB is not, for more than one process: run
  with shm_size of 256 MB or more). 32 MB covers 1024^2 grids (a 21 MB guidance field).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>hpf_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <port_queue_capacity>1024</port_queue_capacity>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>hpf_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="hpf_large_messages" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>hpf_shm_large</transport_id>
        <transport_id>hpf_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
