# One decision of the classifier node (peghole_classifier), published on /peghole/classification
# at the classification rate (50 Hz nominal).
#
# header.stamp: the stamp of the newest wrench sample inside the scored window, so a consumer can
# measure wrench-to-classification latency and match the decision to the reaction it describes.
# header.frame_id: the wrench frame the window was taken in (tool0_controller on the UR driver).
std_msgs/Header header

# The skill whose HMM gives the window the highest log-likelihood ("" when the library is empty).
string best_skill_id

# Every skill scored, in library order, with its HMM log-likelihood of the window (same length).
string[] skill_ids
float64[] log_likelihoods

# Log-likelihood of the window under the threshold model (TM) built from all HMMs.
float64 tm_log_likelihood

# true: the best skill beats the threshold model (a familiar reaction: improve that skill);
# false: unfamiliar (generalise: add a new skill).
bool familiar

# Best skill log-likelihood minus tm_log_likelihood (positive when familiar).
float64 margin

# Number of wrench samples in the scored window.
uint32 window_length
