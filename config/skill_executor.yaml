# Parameters of the skill-execution node (peghole_dmp, console script `skill_executor`):
#   .venv/bin/skill_executor --ros-args --params-file config/skill_executor.yaml -p library:=LIB
# On a full ROS 2 install: ros2 run peghole_dmp skill_executor --ros-args --params-file ...
# Action server /peghole/execute_skill (peghole_interfaces/action/ExecuteSkill): skill_id is a
# skill of the library, "pair:<tag>" (hole_search_<tag> then peg_insertion_<tag>) or "auto".
# Setpoints go to the command topic only while a goal runs. Lengths in m, angles in rad.
# Everything below the command stream settings may also be set at run time (SetParameters on
# /skill_executor/set_parameters, `ros2 param set`); it applies from the next goal.
skill_executor:
  ros__parameters:
    # Skill library directory (library.json, skills/<id>/skill.json + dmp.json); re-read at a
    # goal when library.json changed. Empty: every goal is rejected.
    library: ""

    # Topics (the UR driver's names). With a Robotiq FT300 use
    # wrench_topic: /robotiq_force_torque_sensor_broadcaster/wrench (125 Hz; raise the timeout
    # and max_input_age_s).
    # Joint order of the commands; /joint_states messages are reordered by these names.
    joint_names: ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                  "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    joint_states_topic: "/joint_states"                       # sensor_msgs/JointState
    wrench_topic: "/force_torque_sensor_broadcaster/wrench"   # geometry_msgs/WrenchStamped
    command_topic: "/forward_position_controller/commands"    # std_msgs/Float64MultiArray out
    classification_topic: "/peghole/classification"   # the classifier node's output ("auto")

    # Command stream: a dedicated thread at absolute deadlines. 0.02 s (the DMP period) must be a
    # whole multiple of 1 / command_rate_hz.
    command_rate_hz: 500.0
    # 0: normal scheduling. 1-99: SCHED_FIFO at this priority for the node's threads (needs
    # CAP_SYS_NICE, else a warning and normal scheduling), as for the bridge.
    realtime_priority: 0
    feedback_rate_hz: 10.0            # action feedback (step, phase, wrench)
    diagnostics_rate_hz: 1.0          # /diagnostics: rate, jitter, overruns, goals, stop latency
    stop_record_dir: ""               # a safety stop writes the last 2 s of command ticks there (npz; "" = off)

    # TCP (peg tip) in the flange frame: the cell's fingers 0.1675 m + peg 0.05 m.
    tcp_xyz_m: [0.0, 0.0, 0.2175]
    peg_outline_mm: ""              # hole search: the peg's bottom outline 'x,y; x,y; ...' (mm, TCP frame); with it a search whose tilt found no hole slides sideways ('' = tilt only)

    # Stale input: stop through ruckig when no message arrived for this long (s).
    wrench_timeout_s: 0.1             # no wrench for this long: stop ("stale_wrench"); as the bridge's command watchdog
    joint_state_timeout_s: 0.1        # no joint state: stop ("stale_joint_states")

    # Goal "auto": press on the plate dwell_s after first contact, then take the newest
    # classification stamped at least dwell_s after the contact (best hole_search skill with an
    # insertion partner); none within classification_timeout_s more: stop ("no_classification").
    # 1.8 s = the settle (0.4) + the whole probe (ramps 2 x 0.2, revolution 1.0): the reaction
    # that tells the direction (measured in process, 40 starts, W 50: decided 1.5 s after contact
    # 0.875 right, 1.7 s 0.95, 1.8 s 0.975).
    dwell_s: 1.8                      # contact time before a classification counts (s)
    classification_timeout_s: 3.0     # then wait at most this long for one (s)
    # A hole search or an insertion running longer than this is stopped ("timeout").
    max_stage_time_s: 25.0
    # Full insertion: the TCP at or below insertion_goal_z_m (base frame; the cell's plate top is
    # at z = 0, holes 20 mm deep, 0.5 mm slack) stops the insertion and the goal succeeds.
    # false: the insertion runs its DMP to the end ("not_inserted" is then never reported).
    use_insertion_goal: true          # stop the insertion at the goal height (success)
    insertion_goal_z_m: -0.0195       # TCP height of full insertion (base frame, m)

    # Execution settings (peghole_dmp.execution.ExecutionConfig), as the skills were learned with
    # (peghole_learner.skills.execution_config), except the approach: episodes start 30 mm above
    # the plate, which at 5 mm/s takes longer than a 5 s timeout.
    press_force_n: 10.0               # hole search: press force on the plate (N)
    force_damping: 800.0              # damping of the force-controlled axes (N s/m)
    search_stiffness_xy: 2000.0       # hole search: x, y held at the start (N/m)
    search_rotational_stiffness: [20.0, 20.0, 2.0]      # hole search (N m/rad)
    insertion_rotational_stiffness: [8.0, 8.0, 0.05]    # insertion: yaw nearly free (N m/rad)
    rotational_damping: [1.5, 1.5, 0.3]                 # admittance (N m s/rad)
    contact_force_n: 3.0              # push-back that counts as first contact (N)
    approach_speed_m_s: 0.008         # speed cap while lowering to the plate (m/s)
    # A guarded landing: the plate's height is known (the camera's error is horizontal), so the
    # last approach_slow_distance_m above it run at the skills' own approach speed; the stiff
    # servo turns landing speed into force, and a late input stream adds to it in proportion.
    # The cell's plate top; on a real cell its calibrated height, or approach_slow_distance_m: 0.
    approach_surface_z_m: 0.0         # TCP height of the first contact: the plate top (base frame, m)
    approach_slow_distance_m: 0.004   # land slowly from this height above it (m; 0 = off)
    approach_contact_speed_m_s: 0.005 # speed cap of the landing (m/s)
    approach_timeout_s: 8.0           # no contact within this long: stop ("no_contact")
    # A stream pause: stand still while the newest joint state or wrench is older than this and go on
    # where the skill was (a blind command would lead the arm; the servo closes the lead at once).
    max_input_age_s: 0.006            # above the slowest input's period (s; 125 Hz FT300: 0.012)
    wrench_filter: 0.5                # weight of the newest FT sample in the executor's filter
    phase_coupling: 0.0               # DMP phase stopping (0 = off)
    # Any other scalar or vector field of ExecutionConfig, as execution.<field> (keep these equal
    # to peghole_learner.skills.execution_config; a unit test compares them).
    execution:
      friction_compensation: 0.2          # insertion: friction feed-forward mu (the cell's friction)
      insertion_lateral_damping: 300.0    # insertion: lateral damping (N s/m)
      deep_rotational_stiffness: [6.0, 6.0, 0.05]   # in the hole: gentle upright (N m/rad)
      deep_push_force: 8.0                # in the hole: push floor (N)
      insertion_overrun_steps: 750        # samples allowed past the DMP horizon to reach the bottom
      insertion_overrun_stall_steps: 250  # ... ended early after this many without 1 mm of descent
      contact_settle: 0.4                 # hole search: press the peg flat this long after contact (s)
      contact_probe_deg: 1.5              # hole search: then wobble it once around a cone this wide (deg)
      contact_probe_period: 1.0           # ... in this long (s)
      contact_probe_ramp: 0.2             # ramped in and out over this long (s)
      rim_yaw_stiffness: 2.0              # insertion: yaw held while sliding over the rim (N m/rad)
      rim_rock_deg: 3.5                   # insertion: rock the stuck upright peg +- this about its axis (deg)
      rim_min_press: 4.0                  # insertion: until the peg is in the hole, press at least this (N)
      deep_upright_first_deg: 2.0         # in the hole: push lightly while more than this off vertical (deg)
      upright_hold_speed: 0.0002          # insertion: the DMP's upright waits while the peg slides on this fast (m/s)
      search_sweep_distance: 0.006        # hole search given the peg's outline: slide this far to each side when the tilt found no hole (m; only with peg_outline_mm)
      corner_align_deg: 10.0              # insertion given the peg's outline: turn push and tilt toward the vertex in the hole when it is this far off (deg; only with peg_outline_mm)

    # Safety limits (peghole_dmp.safety.SafetyLimits); any violation stops the arm through ruckig,
    # a force or moment violation within one command period of the sample's arrival.
    max_force_n: 40.0                 # |F| of the FT reading (N)
    max_moment_nm: 6.0                # |M| of the FT reading (N m): the FT300 is 0.22 m above the tip, 6 N m = 27 N there
    workspace_min_m: [0.10, -0.25, -0.04]   # TCP box, base frame (m)
    workspace_max_m: [0.50, 0.25, 0.30]     # upper corner
    joint_margin_rad: 0.05            # margin inside the joint limits
    max_following_error_rad: 0.05     # |setpoint - measured| of any joint
    ik_max_joint_jump_rad: 0.05       # IK change per tick above which the solution is refused
