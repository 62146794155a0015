<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>apr_bringup</name>
  <version>0.1.0</version>
  <description>Launch files and parameter files of APR Pianist: the capture graph and the sim graph.</description>
  <maintainer email="maintainers@apr-pianist.dev">APR Pianist maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- the packages whose nodes the launch files start (their own package.xml pull in the rest) -->
  <exec_depend>apr_hand</exec_depend>
  <exec_depend>apr_capture</exec_depend>
  <exec_depend>apr_retarget</exec_depend>
  <exec_depend>apr_sim</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
