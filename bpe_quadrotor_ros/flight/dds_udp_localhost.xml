<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of every process a flight starts (flight/launch_plan.py, isolation_env): DDS over UDP on the
  loopback interface only, no shared-memory transport, discovery by unicast to 127.0.0.1.

  Read with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT: under LOCALHOST, rmw_fastrtps (Jazzy) replaces the
  transports by shared memory plus UDP whatever the environment says (FASTDDS_BUILTIN_TRANSPORTS included).
  A participant announces itself to the first 64 participant ports of the host (maxInitialPeersRange); Fast DDS
  numbers the participants of a domain on one host from 0.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>bpe_udp_localhost</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <maxInitialPeersRange>64</maxInitialPeersRange>
      <!-- A lockstep fleet publishes every vehicle's motion capture in one burst per step: with the system's default
           socket buffers (212 kB) a 100-vehicle burst overflowed them (the kernel's RcvbufErrors) and samples
           were lost. The kernel caps these at net.core.rmem_max / wmem_max (docs/architecture.md section 2). -->
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="bpe_udp_localhost" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>bpe_udp_localhost</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <initialPeersList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
