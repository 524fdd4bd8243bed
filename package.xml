<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>spm_aec</name>
  <version>0.1.0</version>
  <description>
    Structure-preserving IEEE 118-bus 54-unit grid simulator and decentralized nonlinear
    adaptive excitation controllers (AEC) as ROS 2 nodes, with the RNM-based and IEEE-exciter
    baselines, MCAP recording and bag replay analysis.
  </description>
  <maintainer email="maintainers@spm-aec.invalid">spm_aec maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>spm_msgs</depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
