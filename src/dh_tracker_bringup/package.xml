<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dh_tracker_bringup</name>
  <version>0.1.0</version>
  <description>The dh-tracker graph brought up: its description (nodes, layouts, params files), the graph command, the component container and the launch file, with the params files.</description>
  <maintainer email="dev@dh-tracker.invalid">dh-tracker developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>dh_tracker_msgs</exec_depend>
  <exec_depend>dh_tracker_common</exec_depend>
  <exec_depend>dh_tracker_control</exec_depend>
  <exec_depend>dh_tracker_sim</exec_depend>
  <exec_depend>dh_tracker_bag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
