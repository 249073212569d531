<?xml version="1.0" encoding="UTF-8" ?>
<!-- The graph's DDS traffic on loopback only (docs/safety.md "DDS on loopback"). Every node process gets
     it through FASTDDS_DEFAULT_PROFILES_FILE (the bring-up and the test conftest set it). A stand whose
     LLC PC or operator is on the LAN opts in explicitly: `make stand ARGS="--dds-lan"` (README). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>sea_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="sea_loopback" is_default_profile="true">
    <rtps>
      <!-- UDP on loopback only, no shared memory: Fast DDS 2.14's shared-memory ports are shared state
           between processes, and a peer stopped or killed while writing into one can leave its reader
           deaf for good (the soak: after sea_sim was SIGSTOPped 1-3 s, the supervisor heard nothing more,
           alive and idle in its wait, 2 of 3 runs of one seed; eProsima/Fast-DDS#5469, #2811). Loopback
           UDP costs the lockstep graph nothing measurable here (docs/architecture.md "Transport"). -->
      <userTransports>
        <transport_id>sea_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <!-- A SIGKILLed node's endpoints leave the graph after 3 s, not Fast DDS's default 20 s: a
               respawned supervisor or driver is not refused (or starved) by its dead predecessor. -->
          <leaseDuration><sec>3</sec></leaseDuration>
          <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <!-- A reliable writer that has a sample some reader has not acknowledged announces it every 0.1 s, not
       Fast DDS's default 3 s: a reader starved for a moment (a loaded machine) drops samples (its
       socket buffer full), and a sparse topic (/agent/episode, /safety/status) got a lost one back only
       up to 3 s later (docs/architecture.md "A lost sample"). -->
  <data_writer profile_name="sea_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
