<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cdpm_fk</name>
  <version>0.1.0</version>
  <description>
    Forward kinematics of planar cable-driven parallel mechanisms from cable lengths,
    cable angles, or their maximum-likelihood fusion, with honest covariance
    (Garant et al. 2017, with errata fixed and a Cramer-Rao-efficient estimator).
  </description>
  <maintainer email="cdpm_fk@example.com">cdpm_fk developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- filterpy has no rosdep key in rosdistro; the pip key installs it from PyPI
       (rosdep install uses pip for *-pip keys). See README "On a robot PC". -->
  <exec_depend>python3-filterpy-pip</exec_depend>
  <!-- The bag reader/writer (cdpm_fk.io) uses the `mcap` library, which has neither a
       Debian package nor a rosdep key of its own; rosdistro's pip key
       mcap-ros2-support installs mcap-ros2-support from PyPI, which requires `mcap`
       and so installs it (and its lz4 / zstandard). See README "On a robot PC". -->
  <exec_depend>mcap-ros2-support</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>
  <!-- an independent rosbag2 implementation the bag tests read and write with (pip key) -->
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
