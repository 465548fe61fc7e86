"""Joint-space controller: trajectories are followed in time (the servos track with velocity
feed-forward), future start times hold position, new trajectories preempt."""
import numpy as np

from sim import kinematics as K
from sim.tasks import make_task
from sim.world import World


def test_trajectory_with_velocities_is_tracked_in_time():
    w = World(make_task("press_button"))
    w.reset(seed=0)
    q0 = K.HOME_Q
    q1 = q0 + np.array([0.3, -0.2, 0.2, 0.1, -0.1, 0.4])
    q2 = q0 + np.array([0.5, -0.3, 0.4, 0.2, -0.2, 0.8])
    v1 = (q2 - q0) / 2.0  # pass the via point at the mean speed
    t0 = w.time + 0.5  # starts in the future: hold until then
    w.controller.trajectory([1.0, 2.0], [q1, q2], [v1, np.zeros(6)], start_time=t0)
    w.step(0.45)
    assert np.abs(w.arm_q() - q0).max() < 2e-3
    w.step(t0 + 1.0 - w.time)
    assert np.abs(w.arm_q() - q1).max() < 0.01, w.arm_q() - q1
    assert np.linalg.norm(w.arm_qd() - v1) < 0.1 * np.linalg.norm(v1) + 0.02
    w.step(t0 + 2.5 - w.time)
    assert np.abs(w.arm_q() - q2).max() < 2e-3
    assert not w.controller.busy()


def test_new_trajectory_preempts_and_starts_from_current_reference():
    w = World(make_task("press_button"))
    w.reset(seed=0)
    far = K.HOME_Q + np.array([1.0, 0, 0, 0, 0, 0])
    w.controller.trajectory([3.0], [far])
    w.step(1.0)
    mid = w.arm_q()
    assert 0.05 < mid[0] < 0.95
    back = K.HOME_Q + np.array([0.0, 0.1, 0, 0, 0, 0])
    w.controller.trajectory([1.0], [back])
    w.step(0.05)
    assert abs(w.arm_q()[0] - mid[0]) < 0.05  # no jump
    w.step(1.5)
    assert np.abs(w.arm_q() - back).max() < 2e-3
