# State of the pdfactor node, published on every transition and at a steady rate.
uint8 STATE_IDLE=0
uint8 STATE_WAITING_FOR_INPUTS=1
uint8 STATE_INFERRING=2
uint8 STATE_ACTION_PUBLISHED=3
uint8 STATE_REJECTED=4
uint8 STATE_ERROR=5
uint8 STATE_PAUSED=6

std_msgs/Header header
uint8 state
# Lower-case name of state: idle, waiting_for_inputs, inferring, action_published, rejected, error, paused.
string state_name
# Human-readable reason for the state (why it waits, why an input was rejected, ...).
string reason

string instruction
uint32 episode_id
uint32 keyframes_in_episode
uint64 last_action_sequence

# Age of the newest input of each kind when this status was made, seconds; -1 = never received.
float32 cloud_age_s
float32 joint_state_age_s
float32 instruction_age_s
bool robot_at_rest

# Latency breakdown of the last inference, milliseconds (0 before the first one).
# total = cloud receipt to action publication.
float32 latency_decode_ms
float32 latency_encode_ms
float32 latency_sample_ms
float32 latency_safety_ms
float32 latency_total_ms

# Policy description (preset, weights file) and whether it is untrained (random weights).
string policy
bool untrained
