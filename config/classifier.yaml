# Parameters of the classifier node (peghole_classifier, console script `classifier`):
#   .venv/bin/classifier --ros-args --params-file config/classifier.yaml -p library:=LIB
# On a full ROS 2 install: ros2 run peghole_classifier classifier --ros-args --params-file ...
classifier:
  ros__parameters:
    library: ""                 # skill library (library.json) or HMM library (hmm_library.json) directory
    skill_type: ""              # with a skill library: "hole_search", "peg_insertion", or "" for all
    wrench_topic: /force_torque_sensor_broadcaster/wrench   # the UR driver's wrench (any rate)
    rate_hz: 50.0               # classification rate (the rate the HMMs were trained at)
    window: 50                  # sliding window W, samples at rate_hz
    delta: 0.0                  # familiar when best skill log-likelihood > TM + delta
    hysteresis: 2.0             # nats the margin must cross back before the decision flips
    tm_variant: uniform         # threshold model: "uniform" (the paper) or "lee_kim"
    start: uniform              # window start distribution: "uniform", "stationary" or "model"
    max_gap_s: 0.1              # a longer gap in the wrench stamps resets the window
    stale_after_s: 0.5          # no wrench for longer: diagnostics warn "stale input"
    reload_poll_s: 1.0          # how often the library index is checked for changes on disk
    realtime_priority: 0        # 1-99: SCHED_FIFO for the node's threads (needs CAP_SYS_NICE), as the bridge
