<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>apr_sim</name>
  <version>0.1.0</version>
  <description>MuJoCo 88-key piano with two Shadow Hands, songs, IK prior, piano_sim node and policy server.</description>
  <maintainer email="maintainers@apr-pianist.dev">APR Pianist maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>apr_hand</exec_depend>
  <exec_depend>apr_msgs</exec_depend>  <!-- hand_mirror reads HandSkeleton -->
  <exec_depend>apr_retarget</exec_depend>  <!-- hand_mirror retarget:=inline -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip-only packages have no usable rosdep key (none at all, or a *-pip key that would pip-install
       system-wide, which PEP 668 refuses on Ubuntu 24.04): README's venv (system site packages)
       installs them from requirements.txt. tests/test_package_deps.py checks both lists. -->
  <!-- pip-only: mujoco mink quadprog mido imageio-ffmpeg torch -->
  <!-- torch: python3-torch exists, but Ubuntu's build is older than the pinned CPU wheel that
       loads the trainer's TorchScript exports. mujoco brings glfw, which the viewer of piano_sim uses. -->
  <!-- pip-only: gymnasium -->
  <!-- (gymnasium: apr_sim.gym_env, the Env / VectorEnv interfaces for RL libraries) -->
  <!-- optional: ray -->
  <!-- (imported lazily by the ray env backend only, ray_vec_env.py: pip install -e 'src/apr_sim[ray]') -->
  <!-- optional: mujoco_warp warp -->
  <!-- (imported lazily by the warp env backend only, batched/warp_env.py: pip install -e 'src/apr_sim[warp]',
       mujoco-warp + warp-lang; requirements.txt installs them) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
