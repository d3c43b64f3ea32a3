<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of hpf-mission's private runs (one host, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; docs/runtime.md).
  hpf-mission sets FASTRTPS_DEFAULT_PROFILES_FILE to this file for its node processes unless the environment names
  a profile already; with another RMW it has no effect. The default transports, and two discovery settings:

  - initialAnnouncements: 50 every 0.1 s (Fast DDS default: 5 every 0.1 s). The nodes' processes start over the first
    few seconds of a run; a participant that appears after another's initial announcements has ended was often
    matched only at that one's next periodic announcement, 3 s later: a lifecycle service that took 2.9-3.7 s to
    become ready (measured: five staggered processes, 0.3 s apart, each seen 0.3 s after its start with this).
  - leaseAnnouncement: every 0.5 s (default 3 s): a node restarted later (a respawn) is matched within about 0.5 s.

  Cost: a participant's announcement (a few hundred bytes on the loopback) twice a second.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="hpf_local_mission" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>50</count>
            <period><sec>0</sec><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
