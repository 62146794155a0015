<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>apr_learning</name>
  <version>0.1.0</version>
  <description>Datasets from bags, residual PPO with Adversarial Posture Regularization, baselines and evaluation.</description>
  <maintainer email="maintainers@apr-pianist.dev">APR Pianist maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>apr_hand</exec_depend>
  <exec_depend>apr_capture</exec_depend>
  <exec_depend>apr_retarget</exec_depend>
  <exec_depend>apr_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- pip-only packages have no usable rosdep key (none at all, or a *-pip key that would pip-install
       system-wide, which PEP 668 refuses on Ubuntu 24.04): README's venv (system site packages)
       installs them from requirements.txt. tests/test_package_deps.py checks both lists. -->
  <!-- pip-only: torch rosbags tensorboard -->
  <!-- optional: ray -->
  <!-- (imported lazily by the Ray grid runner, ray_grid.py: pip install -e 'src/apr_learning[ray]') -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
