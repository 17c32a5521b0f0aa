# Parameters of the demo recorder node (peghole_learner, console script `demo_recorder`):
#   .venv/bin/demo_recorder --ros-args --params-file config/recorder.yaml -p output_dir:=DEMOS
# On a full ROS 2 install: ros2 run peghole_learner demo_recorder --ros-args --params-file ...
# It records one rosbag2 (v9, MCAP) per demonstration: a "start" DemoMarker opens
# <output_dir>/<demo_id>/, the "end" marker closes it. `peghole demos record` sets output_dir.
demo_recorder:
  ros__parameters:
    # Directory receiving one bag directory per demonstration (created if missing).
    output_dir: "demos"
    # rosbag2 storage plugin: "mcap" (default of ROS 2 Jazzy) or "sqlite3".
    storage: "mcap"

    # Topics recorded (the UR driver's names). On a real cell with a Robotiq FT300 use
    # wrench_topic: /robotiq_force_torque_sensor_broadcaster/wrench and wrench_rate_hz: 125.0.
    joint_states_topic: "/joint_states"
    wrench_topic: "/force_torque_sensor_broadcaster/wrench"
    tcp_pose_topic: "/tcp_pose_broadcaster/pose"
    # peghole_interfaces/msg/DemoMarker: start / phase / end of each demonstration.
    marker_topic: "/peghole/demo_marker"

    # Expected rates (Hz): stored in each bag's custom_data and checked when bags are verified.
    joint_states_rate_hz: 500.0
    wrench_rate_hz: 500.0
    tcp_pose_rate_hz: 100.0

    # Subscription queue depth of the sensor topics: at 500 Hz a depth of 10 loses messages.
    queue_depth: 500
    # 0: normal scheduling. 1-99: run the recorder's threads under SCHED_FIFO at this priority
    # (needs CAP_SYS_NICE, else a log line and normal scheduling). `peghole demos record`
    # uses 10, as for the bridge: an rclpy recorder needs about a quarter of a core at 1100
    # messages/s and loses messages when starved.
    realtime_priority: 0
