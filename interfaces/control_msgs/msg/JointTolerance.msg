# Tolerance of one single-DOF joint, as in ros-controls/control_msgs 5.x (field-for-field).
# Each value: > 0 is the tolerance, 0 asks for the controller's default, -1 means unlimited.

# Joint the tolerance applies to.
string name
# rad (revolute) or m (prismatic)
float64 position
# rad/s or m/s
float64 velocity
# rad/s^2 or m/s^2
float64 acceleration
