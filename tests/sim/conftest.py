import os

# Headless MuJoCo rendering; chosen before mujoco is first imported (scripts/sim/__init__.py does
# the same for code that imports sim first).
os.environ.setdefault("MUJOCO_GL", "egl")
