# Parameters of the capture graph (capture.launch.py). Keys are ROS parameter names; `<node> --help`
# lists them all. "/**/name" matches the node in any namespace.
/**/quest_bridge:
  ros__parameters:
    bind_address: 127.0.0.1     # 0.0.0.0 for the Wi-Fi route (with https: true)
    port: 8765
    udp_port: 8766
    max_rate: 120.0
    tracking_timeout_s: 0.3
    time_source: capture
    frame_id: quest_local
    topic_prefix: hands         # relative: <namespace>/hands/{left,right}/skeleton
/**/hand_markers:
  ros__parameters:
    topic_prefix: hands
    joint_diameter: 0.012
    bone_width: 0.005
    lifetime_s: 0.5
/**/hand_retargeter:
  ros__parameters:
    wrist_attenuation: 0.8
    wrist_reference: first
    thumb_split: overflow  # or least_strain (docs/retargeting.md, "THJ3 overflow")
/**/reference_recorder:
  ros__parameters:
    storage: mcap
    compression: zstd
    device: Meta Quest 3
    source: quest_bridge webxr
