# The next end-effector keyframe proposed by the pdfactor policy, for a planner bridge.
#
# header.frame_id is the base frame (base_link); header.stamp is the stamp of the
# point cloud this action answers (not the publication time).
std_msgs/Header header

# Target TCP pose (between the finger pads) in header.frame_id.
geometry_msgs/Pose pose

# Gripper state to reach at the target: true = open, false = closed.
bool gripper_open

# true: the planner must take a collision-aware path to the target;
# false: a straight/interpolated path is what the demonstrations did.
bool collision_avoidance

# 0..1: share of the sampled candidates that fell into the chosen mode.
float32 confidence

# The instruction this action answers, and where it sits in the episode.
string instruction
uint32 episode_id
uint32 keyframe_index

# Monotonic per node run; lets a bridge drop duplicates and detect gaps.
uint64 sequence

# true when the policy runs seeded random weights (plumbing only: never execute).
bool untrained
