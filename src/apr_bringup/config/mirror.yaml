# Parameters of the live mirror graph (mirror.launch.py). Keys are ROS parameter names; `<node> --help`
# lists them all. "/**/name" matches the node in any namespace. See docs/mirror.md.
/**/quest_bridge:
  ros__parameters:
    bind_address: 127.0.0.1     # 0.0.0.0 for the Wi-Fi route (with https: true)
    port: 8765
    udp_port: 8766
    max_rate: 120.0             # the page sends every XR frame up to this rate (Quest 3: 72-90 Hz)
    tracking_timeout_s: 0.3     # no frame for this long: the hands are published as lost
    time_source: capture
    frame_id: quest_local
    topic_prefix: hands
    sim_relay: true             # pass the mirror's view, sim hands, keys and notes back to the page
    sim_rate: 72.0              # newest sim frame to each page at most this often (none queued)
/**/hand_markers:
  ros__parameters:
    topic_prefix: hands
    lifetime_s: 0.5
/**/hand_retargeter:
  ros__parameters:
    wrist_attenuation: 0.8
    wrist_reference: first
/**/hand_mirror:
  ros__parameters:
    scale: 1.0                  # forearm motion per wrist motion
    heading: hands              # the player's heading from the line through both resting wrists
    calibration_s: 0.5          # hold both hands still this long, resting as on the keys
    calibration_tolerance: 0.02
    rest_x: 0.06                # the sim pose the calibration maps to (forearm slides, m)
    rest_z: -0.05
    forearm_slides: wide        # room for a player's wrist (pianomime: the training world's 4 cm of height)
    left_rest_y: 0.0
    right_rest_y: 0.0
    max_forearm_speed: 0.5      # m/s: a hand found again far away glides there
    stale_s: 0.25               # an input older than this: the hand is held where it is
    pace: wall                  # real time (live play); input: the capture stamps' clock (replays)
    control_dt: 0.005
    publish_hz: 50.0
    audio: auto                 # live with an audio device, else a WAV at the end
    velocity: 80
    out: out/mirror
    midi_flush_s: 2.0
