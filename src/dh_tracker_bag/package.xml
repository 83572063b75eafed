<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dh_tracker_bag</name>
  <version>0.1.0</version>
  <description>Recorder and player nodes and record/play/info/recover commands for rosbag2 MCAP bags, over a core without rclpy (rosbags + mcap), for machines without rosbag2.</description>
  <maintainer email="dev@dh-tracker.invalid">dh-tracker developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>dh_tracker_common</exec_depend>
  <!-- pip: rosbags, mcap (no rosdep keys on Jazzy) -->
  <exec_depend>python3-yaml</exec_depend>
  <!-- pip: foxglove-sdk (the live WebSocket server), matplotlib (plot) -->
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
