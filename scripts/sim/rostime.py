"""Sim time ↔ ROS time.

Stamps are sim time mapped onto the wall clock at the cell's start:
``ros_ns = epoch_ns + round(sim_time * 1e9)``. The cell paces the simulation against the wall
clock (real time by default), so stamps stay close to the node's clock and ages computed from
them are meaningful; sim time never goes backwards across episodes.
"""
from __future__ import annotations

import time


class SimClock:
    def __init__(self, epoch_ns: int | None = None):
        self.epoch_ns = time.time_ns() if epoch_ns is None else int(epoch_ns)

    def ros_ns(self, sim_time: float) -> int:
        return self.epoch_ns + int(round(sim_time * 1e9))

    def sim_time(self, ros_ns: int) -> float:
        return (int(ros_ns) - self.epoch_ns) * 1e-9


def to_msg_time(ns: int):
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def from_msg_time(t) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)
