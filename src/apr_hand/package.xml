<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>apr_hand</name>
  <version>0.1.0</version>
  <description>The bottom package: OpenXR and Shadow Hand joint orders, the MuJoCo hand model, limits, forward kinematics, the 41-d APR features, shared constants, topic names, QoS profiles and the node shell.</description>
  <maintainer email="maintainers@apr-pianist.dev">APR Pianist maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- pip-only packages have no usable rosdep key (none at all, or a *-pip key that would pip-install
       system-wide, which PEP 668 refuses on Ubuntu 24.04): README's venv (system site packages)
       installs them from requirements.txt. tests/test_package_deps.py checks both lists. -->
  <!-- pip-only: mujoco -->
  <!-- mujoco: the Shadow Hand model and its forward kinematics; the MJCF + meshes come from the
       robopianist wheel (an asset source only, installed without its dependencies) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
