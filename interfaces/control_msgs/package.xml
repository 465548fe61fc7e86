<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>control_msgs</name>
  <version>5.3.0</version>
  <description>
    The subset of ros-controls/control_msgs 5.x (ROS 2 Jazzy) that pdfactor needs: the
    FollowJointTrajectory action with JointTolerance and JointComponentTolerance. The definitions
    are field-for-field the same as upstream, so the action talks to the real UR driver's
    joint_trajectory_controller. No PyPI wheel ships control_msgs; scripts/setup.sh builds this
    package into .venv.
  </description>
  <maintainer email="dev@pdfactor.invalid">pdfactor developers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>trajectory_msgs</depend>
  <depend>action_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
