<?xml version="1.0" encoding="UTF-8" ?>
<!--
  FastDDS (2.14, ROS 2 Jazzy) profile for the rclpy processes of pdfactor: scripts, tests, demo.
  Selected through FASTRTPS_DEFAULT_PROFILES_FILE (set by scripts/env.sh and tests/ros/conftest.py).

  Why: RustDDS (the pdfactor node) sends large samples (clouds, marker arrays) in bursts of
  fragments; FastDDS's default ~208 KB UDP socket buffers overflow and samples are lost.
  4 MB send/listen buffers fix it. The kernel caps them at net.core.rmem_max / wmem_max
  (scripts/setup.sh raises those to 4 MB when it can). Transports stay the defaults (UDPv4 + SHM).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="pdfactor_rclpy_participant" is_default_profile="true">
    <rtps>
      <sendSocketBufferSize>4194304</sendSocketBufferSize>
      <listenSocketBufferSize>4194304</listenSocketBufferSize>
    </rtps>
  </participant>
</profiles>
