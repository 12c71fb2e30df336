# ROS topic map of the simulated hand (`dpmpb ros sim --env hand`), merged onto configs/hand.yaml by `dpmpb ros`.
# The muscles as one JointState (length as position, tension as effort, by muscle name), the wrist joints as
# another, the touch sensors as an array; the command is the change of the eight muscle targets. At 10 Hz the
# simulation (0.2 s a step) runs twice as fast as real time.
ros:
  period: 0.1
  state:
    - {signal: l, topic: /hand/muscles, type: sensor_msgs/JointState, field: position,
       names: [FCR, FCU, ECR, ECU, FDP, EDC, FPL, EPL]}
    - {signal: f, topic: /hand/muscles, type: sensor_msgs/JointState, field: effort,
       names: [FCR, FCU, ECR, ECU, FDP, EDC, FPL, EPL]}
    - {signal: theta, topic: /hand/joint_states, type: sensor_msgs/JointState, field: position,
       names: [wrist_pitch, wrist_yaw]}
    - {signal: F, topic: /hand/touch, type: std_msgs/Float64MultiArray, field: data}
  command:
    - {signal: dl_ref, topic: /hand/cmd, type: std_msgs/Float64MultiArray, field: data}
