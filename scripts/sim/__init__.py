"""Simulated UR5e + Robotiq 2F-85 workcell (MuJoCo) for pdfactor: world, tasks, scripted expert,
and rclpy fake camera / fake robot nodes. Headless rendering uses EGL unless MUJOCO_GL says
otherwise; it must be chosen before ``mujoco`` is first imported, hence here."""
import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")
