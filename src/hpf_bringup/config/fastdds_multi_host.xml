<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for hpf-nav across several hosts (docs/reliability.md). Use it with
    export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>
  on every host. It is the default transports (shared memory on the host, UDPv4 between hosts) with ONE
  change: UDP sends never block. With the default blocking send, a cut link fills the sending socket's
  buffer (the kernel holds packets for a peer it cannot resolve) and publish() blocks until the link is
  back: measured 1.5-2.3 s frozen on the vehicle side in a 3 s cut, longer than the failsafe it must allow.
  With non_blocking_send a sample for an unreachable peer is dropped instead (reliable topics repair it
  once the link is back; the heartbeats are best effort anyway).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>hpf_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>hpf_udp_non_blocking</transport_id>
      <type>UDPv4</type>
      <non_blocking_send>true</non_blocking_send>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="hpf_multi_host" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>hpf_shm</transport_id>
        <transport_id>hpf_udp_non_blocking</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
