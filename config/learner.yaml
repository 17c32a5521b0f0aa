# Parameters of the learner node (peghole_learner, console script `learner`):
#   .venv/bin/learner --ros-args --params-file config/learner.yaml -p library:=LIB \
#       -p skill_id:=hole_search_d030 -p out_dir:=RUN
# On a full ROS 2 install: ros2 run peghole_learner learner --ros-args --params-file ...
# `peghole learn --runner graph` starts it with the sim bridge and the skill executor and sets
# the run's parameters. It runs iPoWER (process: improve) or gPoWER (process: generalise) episodes
# through /peghole/reset_episode and the /peghole/execute_skill action, publishes
# /peghole/episode and /peghole/learner/progress, checkpoints into out_dir every iteration and
# writes the learned skill into the library as a new version; then it exits.
learner:
  ros__parameters:
    library: ""                 # the skill_executor's library directory
    skill_id: ""                # e.g. hole_search_d030 or peg_insertion_d030 ("" with process auto)
    process: "improve"          # improve (iPoWER), generalise (gPoWER, new skill <id>_g<n>) or auto:
                                # Algorithm 1 from a probe episode and the classifier node's decision
    classification_topic: "/peghole/classification"  # process auto: the classifier's decisions
    shape: "rect"               # rect, triangle, pentagon, hexagon, star (config/shapes.yaml)
    direction_deg: -1.0         # start direction (hole frame, 0-360 deg); negative: the skill's own
    seed: 0                     # exploration, episode starts and vision error derive from it
    out_dir: ""                 # run directory: checkpoint/ and run.json
    # Budgets; 0 or "" keep config/learning.yaml's (max_iterations, rollouts_per_iteration, ...).
    iterations: 0               # maximum iterations
    rollouts_per_iteration: 0   # K exploration rollouts per iteration
    evaluate_every: 0           # a noise-free evaluation every n iterations
    length_update: ""           # iPoWER's T update: iteration, pool or guarded
    learning_yaml: ""           # rewards and learner settings ("": config/learning.yaml)
    retrain_hmm: true           # Algorithm 2/3 line 15: the HMM from the learned policy's reactions
    verify_depth_mm: 5.0        # a learned hole search is verified with the peg this deep in the hole
    goal_timeout_s: 120.0       # longest wait for one execute_skill result
    probe_attempts: 2           # process auto: a probe stopped before its search is run again, up to this many
    server_timeout_s: 60.0      # wait for the reset service and the action server
