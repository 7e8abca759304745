<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of every process of a run: UDPv4 on 127.0.0.1 only (belt and braces on top of
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST). Shared memory is left out on purpose: a process killed
     while writing into a peer's shared-memory port stalled that port for the other writers (seen: a
     live actuator's message held up for more than 0.5 s after the other actuator was SIGKILLed). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="loopback_udp" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!-- Reliable writers announce what they hold every 50 ms (Fast DDS's default: every 3 s), so a sample a
         reader missed (a paused or overloaded process) is repaired within a step or two of the pause, not
         seconds later: measured, a 2 s SIGSTOP of the controller held the lock-step 5.1 s with the default. -->
    <data_writer profile_name="lockstep_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>50000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
