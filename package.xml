<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bpe_quadrotor_ros</name>
  <version>0.1.0</version>
  <description>
    Bearing-based leader-follower formation tracking for PX4 quadrotors (Doodeman et al.):
    follower and leader nodes that send attitude-rate and thrust setpoints over MAVLink,
    a SITL-like mock vehicle, and an offline simulator that reproduces the paper.
  </description>
  <maintainer email="maintainers@bpe-quadrotor.org">bpe_quadrotor_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>bpe_quadrotor_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pymavlink-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
