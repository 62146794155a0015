rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    apr_capture: '{"capture_rate_hz": 30.0, "device": "SYNTHETIC (apr_capture.synthetic_capture,
      seed 0)", "notes": "SYNTHETIC casual piano playing, 20 s, 30 Hz, both hands;
      not a real capture", "recorded_on": "vm", "recorder": "apr_capture.reference_recorder",
      "source": "capture_replay -> quest_bridge (UDP) -> reference_recorder", "started_unix_s":
      1797145454.1589918, "synthetic": true, "topics": ["/apr/hands/left/skeleton",
      "/apr/hands/right/skeleton"]}'
  duration:
    nanoseconds: 19214936814
  files:
  - duration:
      nanoseconds: 19214936814
    message_count: 1125
    path: synthetic_reference.mcap
    starting_time:
      nanoseconds_since_epoch: 1797145454244912039
  message_count: 1125
  relative_file_paths:
  - synthetic_reference.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1797145454244912039
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /apr/capture/metadata
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 562
    topic_metadata:
      name: /apr/hands/left/skeleton
      offered_qos_profiles: []
      serialization_format: cdr
      type: apr_msgs/msg/HandSkeleton
      type_description_hash: 
        RIHS01_50ce193f1d99d4908ef7e30b17dc4a6e86004fbc95cb991f8aa7113dace35795
  - message_count: 562
    topic_metadata:
      name: /apr/hands/right/skeleton
      offered_qos_profiles: []
      serialization_format: cdr
      type: apr_msgs/msg/HandSkeleton
      type_description_hash: 
        RIHS01_50ce193f1d99d4908ef7e30b17dc4a6e86004fbc95cb991f8aa7113dace35795
  version: 9
