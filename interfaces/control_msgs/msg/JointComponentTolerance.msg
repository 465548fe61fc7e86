# Tolerance of one component of a multi-DOF joint, as in ros-controls/control_msgs 5.x
# (field-for-field). Values as in JointTolerance: > 0 tolerance, 0 default, -1 unlimited.

# Which component `component` names.
uint16 X_AXIS=1
uint16 Y_AXIS=2
uint16 Z_AXIS=3
uint16 TRANSLATION=4
uint16 ROTATION=5

# Multi-DOF joint the tolerance applies to.
string joint_name
# One of the constants above.
uint16 component
float64 position
float64 velocity
float64 acceleration
