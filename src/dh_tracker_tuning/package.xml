<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dh_tracker_tuning</name>
  <version>0.1.0</version>
  <description>Closed-loop evaluation of the tracker on episodes (reference runner, batch evaluator, compiled kernels), PSO tuning of its hyperparameters (the paper's Algorithm 1), episode bags, the tuner node and the paper study.</description>
  <maintainer email="dev@dh-tracker.invalid">dh-tracker developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>dh_tracker_msgs</exec_depend>
  <exec_depend>dh_tracker_common</exec_depend>
  <exec_depend>dh_tracker_control</exec_depend>
  <exec_depend>dh_tracker_sim</exec_depend>
  <exec_depend>dh_tracker_bag</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pip: numba; optional: dask, distributed (no rosdep keys on Jazzy) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
