# A marker of one demonstration, published on /peghole/demo_marker by whoever runs the
# demonstrations: the teaching stand-in's driver (`peghole demos record`), or a pedal / GUI
# while a person guides the real arm in freedrive.
#
# The demo recorder (peghole_learner, console script demo_recorder) opens a bag named demo_id
# on event "start", writes every marker into it with the sensor topics, and closes the bag on
# event "end". The loader cuts the skill segments from the "phase" markers.
#
# header.stamp: when the event happened, on the clock of the sensor stamps (wall clock).
std_msgs/Header header

# "start" (open a bag), "phase" (a new phase/skill begins at header.stamp), "end" (close it).
string EVENT_START="start"
string EVENT_PHASE="phase"
string EVENT_END="end"
string event

# The demonstration: its index in the session and its bag's directory name (e.g. rect_d30_0;
# letters, digits, '_', '-', '.' only).
uint32 demo_index
string demo_id

# What begins at header.stamp: the skill ("hole_search", "peg_insertion", or "" outside both
# skills) and the demonstrator's phase name (e.g. "press", "two_point"; free text on a real cell).
string skill
string phase

# The setup: peg shape name, direction of the peg's start offset from the hole (deg, in the
# hole frame; NaN when unknown), whether that direction was actually staged (false: requested
# only), and the seed of the episode (0 on a real cell).
string shape
float64 direction_deg
bool direction_staged
uint32 seed

# Valid on event "end": whether the demonstration succeeded, and why not.
bool success
string reason
