<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>peghole_sim_bridge</name>
  <version>0.1.0</version>
  <description>MuJoCo stand-in for a UR3 cell: UR3 arm, FT300 sensor, gripper, wrist camera, five peg/hole shapes, scripted teacher, and a bridge node on the UR driver's topics.</description>
  <maintainer email="dev@peghole.invalid">peghole developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>peghole_interfaces</exec_depend>
  <exec_depend>peghole_dmp</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- From PyPI (no rosdep key): mujoco==4.0.1, ur-analytic-ik; see ros2_ws/README.md. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
