<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dh_tracker_control</name>
  <version>0.1.0</version>
  <description>Double-helix PSF estimator-controller node, episode supervisor, graph launcher, reference runner and evaluation, over a pure-numpy core.</description>
  <maintainer email="dev@dh-tracker.invalid">dh-tracker developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>dh_tracker_msgs</exec_depend>
  <!-- evaluation, the reference runner and the tuner simulate episodes; the tracker node
       itself imports nothing from dh_tracker_sim but its range checks -->
  <exec_depend>dh_tracker_sim</exec_depend>
  <!-- episode bags (episode_bags.py, episode_library) -->
  <exec_depend>dh_tracker_bag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
