<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the dh-tracker workspace: loopback only, for real.

  With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, rmw_fastrtps (Jazzy, Fast DDS 2.14) sends
  discovery to 127.0.0.1 only, but adds its own UDPv4 transport on every interface and an
  "any address" metatraffic locator: each participant advertises the host's own address.
  This profile is the loopback configuration instead: shared memory plus UDPv4 restricted
  to 127.0.0.1, builtin transports off, discovery by initial peers on 127.0.0.1, no
  multicast. It takes effect with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (the rmw
  then keeps the profile's discovery settings); test/graph/test_loopback.py checks that
  every locator a participant advertises is loopback.

  Applied by env.sh and by the nodes and commands (dh_tracker_common.dds.use_loopback_profile)
  when ROS_AUTOMATIC_DISCOVERY_RANGE is unset or LOCALHOST, the RMW is Fast DDS and neither
  FASTRTPS_DEFAULT_PROFILES_FILE nor FASTDDS_DEFAULT_PROFILES_FILE is set. Opt out with
  ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (other hosts) or by setting your own profile file.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>dh_tracker_shm</transport_id>
        <type>SHM</type>
        <!-- Opening another participant's port checks its listeners and, when one is idle
             since the last watchdog check, sleeps healthy_check_timeout_ms / 3 before
             checking again, holding the participant's send lock: with the default 1000 ms
             every publish of the participant waited 333 ms (a real-time tracker lost the
             particle; bench/bench_publish_stall.py reproduces it). 150 ms bounds that wait
             at 50 ms; a listener that cannot run for ~150 ms is then taken for dead and its
             port re-created (Fast DDS's listener regenerates it). -->
        <healthy_check_timeout_ms>150</healthy_check_timeout_ms>
        <!-- Each reader's port queues 8192 samples (default 512) before a writer drops
             into it: at a real-time recording's ~6,000 messages a second the recorder
             may then fall ~1.4 s behind (not 0.09 s) before writers drop samples and have
             to repair them, re-sending in bursts from the loop's FIFO threads under the
             writer's lock. Recording every topic in real time, the particle was lost
             within 2 s with 512, after 6-19 s with 8192 (docs/performance.md,
             "Recording a real-time run"). -->
        <port_queue_capacity>8192</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>dh_tracker_udp_loopback</transport_id>
        <type>UDPv4</type>
        <!-- participants on this host found through initial peers 127.0.0.1, ids 0..31 -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="dh_tracker_loopback" is_default_profile="true">
      <rtps>
        <builtin>
          <!-- A participant learns of one created after it from that one's initial
               announcements, but the newer one learns of the older only from the older's
               periodic announcement (default every 3 s), and no endpoint matches before:
               a reader started before the graph (a recorder, a live view, a test) matched
               the graph's writers 0-2.8 s after they were created (8 tries), 0-0.44 s
               with a period of 0.5 s. Each announcement is one small message to each
               known participant. -->
          <discovery_config>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
          </discovery_config>
          <!-- discovery: unicast to 127.0.0.1 only; no multicast locator is created when
               a unicast one is given -->
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
        </builtin>
        <userTransports>
          <transport_id>dh_tracker_shm</transport_id>
          <transport_id>dh_tracker_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!-- Reliable repair for a reader that fell behind (a recorder or a supervisor on a busy
         machine): a reader asks for what it missed only when a heartbeat comes, and Fast
         DDS's default period is 3 s, by when a keep-last 1000 writer at 2 kHz has long
         overwritten the samples (a real-time recording lost runs of up to 2,681
         consecutive scans). Every 20 ms the reader learns what it lacks while the writer
         still has it. -->
    <data_writer profile_name="dh_tracker_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
