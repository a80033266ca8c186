<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vibr_learner</name>
  <version>0.1.0</version>
  <description>VIBR-SAC learner, single-camera policy node, MCAP episode recording and curriculum evaluation.</description>
  <maintainer email="maintainers@vibr-ros.org">VIBR-ROS maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>vibr_interface</exec_depend>
  <exec_depend>vibr_msgs</exec_depend>
  <exec_depend>vibr_params</exec_depend>
  <exec_depend>vibr_sim</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <!-- pip only (no rosdep key), pinned in ros_ws/requirements.txt: torch, mcap, mcap-ros2-support,
       rliable, tensorboard. tests/test_package_manifests.py checks both lists against the imports. -->

  <exec_depend>ros2launch</exec_depend>  <!-- launch/*.launch.yaml -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
