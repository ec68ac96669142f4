<?xml version="1.0" encoding="UTF-8" ?>
<!--
  groot-ros Fast DDS profile (docs/architecture.md). Loaded by every process the project
  starts through FASTRTPS_DEFAULT_PROFILES_FILE.
  - 16 MiB shared-memory segment: the default 512 KiB segment drops about 2/3 of best-effort 640x480 frames.
  - UDP bound to 127.0.0.1 only: discovery and data never leave this host.
  - 20 initial announcements every 100 ms and a 1 s lease announcement: removes the ~3 s discovery stalls.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_big</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="groot_localhost" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          <initialAnnouncements>
            <count>20</count>
            <period><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
      <userTransports>
        <transport_id>shm_big</transport_id>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
