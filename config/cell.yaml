# The simulated cell (peghole_sim_bridge.cell.CellConfig). Lengths in metres unless named _mm.
shapes_yaml: shapes.yaml            # relative to this file
hole_nominal_xy: [0.30, 0.0]        # hole plate in front of the UR3 base
hole_placement_xy_range: 0.02       # true hole sampled +- 20 mm around nominal per episode
hole_yaw_range_deg: 15.0            # and +- 15 deg in yaw
max_penetration_m: 0.0001           # the per-side gap; deeper penetration fails the episode
start_height_m: 0.03                # peg tip above the plate at reset
camera_width: 320
camera_height: 240
ft_average_steps: 2                 # FT reading = mean of the last 2 physics steps (one 500 Hz period),
                                    # phase-independent in contact (see CellConfig); 1 = the raw step
vision:                             # the paper's vision error
  enabled: true
  pos_min_mm: 5.0
  pos_max_mm: 10.0
  yaw_min_deg: 2.0
  yaw_max_deg: 3.0
noise:                              # FT300-like sensor noise (N, N m)
  force_std: 0.15
  moment_std: 0.005
  bias_force_std: 0.3
  bias_moment_std: 0.01
  bias_time_constant_s: 60.0
contact:                            # peg/plate contact: holds a 0.2 mm clearance
  friction: 0.2
  solref: [0.004, 1.0]
  solimp: [0.95, 0.99, 0.0005, 0.5, 2.0]
  condim: 4
  multiccd: false                   # MuJoCo multi-CCD: on, a corner on a seam of the hole's pieces makes
                                    # false 0.2-1 mm contacts (ContactSettings.multiccd)
