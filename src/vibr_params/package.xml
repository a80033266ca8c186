<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vibr_params</name>
  <version>0.1.0</version>
  <description>A node's parameters as one dataclass of described fields, from which the ROS parameter declarations, their descriptions and the installed YAML defaults come; shared by the vibr_sim and vibr_learner nodes (the learner imports no simulator code).</description>
  <maintainer email="maintainers@vibr-ros.org">VIBR-ROS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
