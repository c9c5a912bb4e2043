<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fpm_guard</name>
  <version>0.1.0</version>
  <description>Singularity guard for Gough-Stewart platforms (6-6 fully-parallel mechanisms) and their m-n variants: the explicit singularity polynomial, margins, exact segment checks and a ROS 2 safety-filter node.</description>
  <maintainer email="fpm-guard@example.com">fpm_guard developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- guard.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <!-- optional, not declared: fpm-guard bag reads bags with rosbags (pip
       install rosbags), fpm-guard locus png draws with matplotlib
       (python3-matplotlib); each command says so when its library is
       missing. fpm-guard check writes its JSON lines faster with orjson
       and shows a progress bar with tqdm where they are installed, and
       the same output without them -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
