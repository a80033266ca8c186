<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vibr_interface</name>
  <version>0.1.0</version>
  <description>One place for what the VIBR-ROS nodes share: topic and service names, their QoS, stamp conversions and a ROS-free twin of vibr_msgs/StepInfo. The package itself imports no ROS; vibr_interface.ros holds the rclpy side (QoS profiles, builtin_interfaces stamps, messages from the twin).</description>
  <maintainer email="maintainers@vibr-ros.org">VIBR-ROS maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- vibr_interface.ros only; the rest is plain Python. -->
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>vibr_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
