<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bpe_quadrotor_interfaces</name>
  <version>0.1.0</version>
  <description>
    Messages of bpe_quadrotor_ros: a vehicle's mission state, the per-tick control terms, the formation's start,
    land-all and lockstep answers, each message the formation sends to itself with an authentication field.
  </description>
  <maintainer email="maintainers@bpe-quadrotor.org">bpe_quadrotor_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
