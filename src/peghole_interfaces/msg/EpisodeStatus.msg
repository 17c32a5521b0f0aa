# Progress and outcome of one learning episode (peghole_learner), published on /peghole/episode
# when the phase changes and once more when the episode ends.
std_msgs/Header header

# Index of the episode within the learning run (0-based) and the run's identifier.
uint32 episode
string run_id

# The skill being executed and the decision that chose it ("improve", "generalise", "demo", "").
string skill_id
string decision

# The cell setup of the episode: shape name and the seed passed to the reset service.
string shape
uint32 seed

# Phase name: "reset", "approach", "search", "insert", "done", "failed".
string phase

# Controller steps executed so far and the reward accumulated so far (paper eq. 8/9).
uint32 steps
float64 reward

# Valid once phase is "done" or "failed".
bool success
string reason

# Largest peg/hole penetration since the reset (m) and insertion depth reached (m).
float64 max_penetration_m
float64 insertion_depth_m
