<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>apr_capture</name>
  <version>0.1.0</version>
  <description>Meta Quest 3 hand tracking bridge, capture replay and reference bag recorder.</description>
  <maintainer email="maintainers@apr-pianist.dev">APR Pianist maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>apr_hand</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>apr_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-cryptography</exec_depend>
  <exec_depend>python3-ruamel.yaml</exec_depend>
  <!-- pip-only packages have no usable rosdep key (none at all, or a *-pip key that would pip-install
       system-wide, which PEP 668 refuses on Ubuntu 24.04): README's venv (system site packages)
       installs them from requirements.txt. tests/test_package_deps.py checks both lists. -->
  <!-- pip-only: websockets rosbags lz4 backports.zstd -->
  <!-- websockets: Ubuntu 24.04's python3-websockets (10.x) predates websockets.asyncio (13+) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
