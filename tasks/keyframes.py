"""Keyframes per arm: the paper's adaptation of PerAct's heuristic.

A frame is a keyframe for an arm when that arm's gripper state changes, at the last frame, or when
the arm has stopped (all joint velocities within ``stopping_delta`` and the gripper unchanged over
the neighbouring frames); after a stop, the next ``stopped_buffer_timesteps`` frames cannot be a
stop keyframe (4 for the acting arm, 12 for the stabilizing arm by default).
"""
from __future__ import annotations

import numpy as np

ACTING_BUFFER = 4
STABILIZING_BUFFER = 12


def _is_stopped(gripper_open, joint_velocities, i, stopped_buffer, delta) -> bool:
    T = len(gripper_open)
    next_is_final = i == T - 2
    no_change = (i < T - 2 and gripper_open[i] == gripper_open[i + 1] and gripper_open[i] == gripper_open[i - 1]
                 and gripper_open[i - 2] == gripper_open[i - 1])
    small = bool(np.allclose(joint_velocities[i], 0.0, atol=delta))
    return stopped_buffer <= 0 and small and not next_is_final and no_change


def keyframes(gripper_open, joint_velocities, stopped_buffer_timesteps: int = ACTING_BUFFER,
              stopping_delta: float = 0.1) -> list[int]:
    """Indices of one arm's keyframes in a trajectory (frame 0 is never one)."""
    g = np.asarray(gripper_open) >= 0.5
    v = np.asarray(joint_velocities)
    out: list[int] = []
    prev = g[0]
    buf = 0
    for i in range(len(g)):
        stopped = i >= 2 and _is_stopped(g, v, i, buf, stopping_delta)
        buf = stopped_buffer_timesteps if stopped else buf - 1
        last = i == len(g) - 1
        if i != 0 and (g[i] != prev or last or stopped):
            out.append(i)
        prev = g[i]
    if len(out) > 1 and out[-1] - 1 == out[-2]:
        out.pop(-2)
    return out
