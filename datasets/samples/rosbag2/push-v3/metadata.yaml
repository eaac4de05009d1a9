rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 9325327248
  files:
  - duration:
      nanoseconds: 9325327248
    message_count: 673
    path: push-v3.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000972817
  message_count: 673
  relative_file_paths:
  - push-v3.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1700000000000972817
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 267
    topic_metadata:
      name: /robot/cmd
      offered_qos_profiles: ''
      serialization_format: cdr
      type: fasttok_msgs/msg/EefDelta
      type_description_hash: 
        RIHS01_68ded2fe2564fec2e7289b3efbe794901a4b45bd568589f9d790eb7247e0ee8b
  - message_count: 267
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: ''
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 135
    topic_metadata:
      name: /robot/state
      offered_qos_profiles: ''
      serialization_format: cdr
      type: std_msgs/msg/Float64MultiArray
      type_description_hash: 
        RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f
  - message_count: 4
    topic_metadata:
      name: /rosout
      offered_qos_profiles: ''
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  version: 8
