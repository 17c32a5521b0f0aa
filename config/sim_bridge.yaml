# Parameters of the sim bridge node (peghole_sim_bridge, console script `sim_bridge`):
#   .venv/bin/sim_bridge --ros-args --params-file config/sim_bridge.yaml
# On a full ROS 2 install: ros2 run peghole_sim_bridge sim_bridge --ros-args --params-file ...
# The node stands in for ur_robot_driver + the FT300 driver + a camera driver on their topics.
sim_bridge:
  ros__parameters:
    # module:Class of the simulated cell. Only tests inject a drop-in with the same API here.
    cell_class: "peghole_sim_bridge.cell:Cell"
    # Cell settings (peghole_sim_bridge.cell.CellConfig YAML). Empty: the repository's
    # config/cell.yaml. A relative path is taken from the working directory.
    cell_config: ""
    # The episode loaded at start (the reset service loads others).
    initial_shape: "rect"             # a shape of config/shapes.yaml
    initial_seed: 0                   # seeds placement, vision error and sensor noise

    # Publishing rates (Hz). The physics itself runs at the cell's step, 1 kHz, in real time.
    joint_state_rate_hz: 500.0        # /joint_states, as the UR driver
    wrench_rate_hz: 500.0             # /force_torque_sensor_broadcaster/wrench, as the UR driver
    tcp_pose_rate_hz: 100.0           # /tcp_pose_broadcaster/pose
    speed_scaling_rate_hz: 10.0       # /speed_scaling_state_broadcaster/speed_scaling
    hole_estimate_rate_hz: 1.0        # /hole_pose_estimate (also sent at once after each reset)
    diagnostics_rate_hz: 2.0          # /diagnostics: counters, mode, physics fault
    camera_enabled: true              # /wrist_camera/image_raw (rgb8) and camera_info
    camera_rate_hz: 5.0               # rendered off the physics thread from state snapshots

    # Speed scaling (percent, (0, 100]): reported on its topic, and the rate at which
    # JointTrajectory goals advance (as scaled_joint_trajectory_controller).
    speed_scaling_percent: 100.0

    # Command watchdog: when /forward_position_controller/commands stays silent longer than
    # this (s), the arm holds and one warning is logged; the next valid command resumes.
    command_timeout_s: 0.1
    # How the arm holds on timeout: "current_position" (stop where it is, as a protective stop)
    # or "last_setpoint" (keep the last accepted setpoint).
    watchdog_hold: "current_position"

    # Command guard: a streamed setpoint further than this (rad, any joint) from the previous
    # setpoint (or from the held position) is rejected. 0.05 rad covers a 500 Hz stream at the
    # UR3's top wrist speed with several lost messages, and stops a wild jump.
    max_command_step_rad: 0.05
    # Joint speed limits (rad/s) that JointTrajectory goals are checked against (UR3:
    # 180 deg/s base, shoulder, elbow; 360 deg/s wrists). Joint position limits come from the cell.
    max_joint_velocity_rad_s: [3.141592653589793, 3.141592653589793, 3.141592653589793,
                               6.283185307179586, 6.283185307179586, 6.283185307179586]
    # At most one log line per rejection reason per period (s); the number suppressed is logged.
    reject_log_period_s: 1.0
    # 0: normal scheduling. 1-99: run the bridge's threads under SCHED_FIFO at this priority
    # (as the UR driver's control thread on a real-time robot PC), which keeps the 1 kHz
    # deadlines under competing load; needs CAP_SYS_NICE (else a warning, normal scheduling).
    # The render process always runs at normal, lowered priority.
    realtime_priority: 0
    # If the physics thread falls behind its deadlines by more than this (s), it drops the lag
    # (counted as an overrun on /diagnostics) instead of racing to catch up.
    max_lag_s: 0.05

    # Frames, as the UR driver names them.
    wrench_frame_id: "tool0_controller"   # frame of the wrench (the FT sensor, axes as tool0)
    base_frame_id: "base"                 # frame of the tcp pose and the hole estimate
