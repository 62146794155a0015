# Parameters of the sim graph (sim.launch.py). Keys are ROS parameter names; `piano_sim --help`
# and `policy_server --help` list them all. "/**/name" matches the node in any namespace.
/**/piano_sim:
  ros__parameters:
    seed: 0
    max_steps: -1               # -1: the whole song
    policy_timeout: 0.25
    server_wait: 60.0
    publish_clock: true
/**/policy_server:
  ros__parameters:
    obs_dim: 0                  # 0: from the checkpoint's metadata
