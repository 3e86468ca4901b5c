<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>hydraulic_arc</name>
  <version>0.1.0</version>
  <description>Adaptive robust motion control (Yu and Qi 2014: simplified DCARC with varying-boundary
    discontinuous projection) of a hydraulic rotary servo axis: controller, simulated actuator,
    MCAP recorder and offline analysis tools.</description>
  <maintainer email="hydraulic-arc@example.com">hydraulic_arc maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- For the tools verbs on a rig (analyze plot, identify); the nodes do not import them. -->
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- numba (python3-numba exists, but pip's release is pinned to one that supports numpy 1.26),
       ruckig (its Python bindings: the ROS ruckig package is the C++ library), mcap and
       mcap-ros2-support come from pip, into the venv: requirements-rig.txt (README, On a rig).
       optuna, dask and distributed (the tools extra) likewise. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
