<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.1.0</version>
  <description>tf2_msgs/msg/TFMessage alone, generated from its upstream definition (one field, geometry_msgs/TransformStamped[] transforms, so its type hash is upstream's) for ROS 2 from PyPI, which has no tf2_msgs wheel. Built by tendon_arm_ros' scripts/setup.sh only where tf2_msgs is not installed.</description>
  <maintainer email="maintainers@tendon-arm.dev">tendon_arm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
