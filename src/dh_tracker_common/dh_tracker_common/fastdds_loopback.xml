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
        <!-- healthy_check_timeout_ms stays at Fast DDS's 1000 ms. A listener that has not
             run for that long is taken for dead and its port re-created; a reader process
             stopped for 600 ms at a time (bench/bench_slow_reader.py) then at times never
             received again: 2 of 17 trials at 150 ms, 0 of 11 at 1000 ms. The cost: a
             participant opening a port whose listener is idle may wait 1000 / 3 ms in its
             first publish to it (bench/bench_publish_stall.py, docs/performance.md). -->
        <!-- Each reader's port queues 8192 samples (default 512) before a writer drops
             into it: at a real-time recording's ~6,000 messages a second the recorder
             may then fall ~1.4 s behind (not 0.09 s) before writers drop samples and have
             to repair them, re-sending in bursts from the loop's FIFO threads under the
             writer's lock. Recording every topic in real time, the particle was lost
             within 2 s with 512, after 6-19 s with 8192 (docs/performance.md,
             "Recording a real-time run"). -->
        <port_queue_capacity>8192</port_queue_capacity>
        <!-- A port's queue holds descriptors of buffers in the writer's segment, so a reader
             can fall behind only as far as that segment holds: with Fast DDS's default
             512 KiB (~3,000 of the loop's messages, 0.25 s at 2 kHz) a writer that needs a
             buffer invalidates the oldest one still queued for a slow reader, which must
             then be repaired, and the repairs take buffers too (Fast DDS's warning "Buffer
             is being invalidated, segment_size may be insufficient"). The live view's graph
             (lockstep, recorder, viewers, bridge) beside three busy processes had 275-8,615
             of them in 3 of 7 runs at 512 KiB, and 0 of 10 at 4 MiB but one, right after a
             starved listener's port was re-created (docs/performance.md). 4 MiB holds a
             full queue of the loop's messages (~200 bytes each with their headers). Each
             process maps (and zeroes) its segment once. -->
        <segment_size>4194304</segment_size>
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
