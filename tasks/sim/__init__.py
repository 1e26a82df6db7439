"""Simulator backends behind one interface (``tasks.sim.base``): the scene, robot, executor and
task files talk to a ``Sim`` and a ``KinematicsModel`` and never import a simulator.

Backends load lazily, so a machine without SAPIEN (or without a Vulkan device) runs PyBullet.
"""
from __future__ import annotations

import importlib

from tasks.sim.base import Contact, KinematicsModel, RendererUnavailable, RenderResult, Sim

#: backend name -> "module:class"
BACKENDS: dict[str, str] = {"pybullet": "tasks.sim.pybullet_sim:PyBulletSim",
                            "sapien": "tasks.sim.sapien_sim:SapienSim"}
#: kinematics model name -> "module:class" (the arm's IK/FK; a model of the URDF, not of a world)
KINEMATICS: dict[str, str] = {"pybullet": "tasks.sim.pybullet_sim:PyBulletKinematics"}


def _load(table: dict[str, str], name: str, what: str):
    if name not in table:
        raise ValueError(f"unknown {what} {name!r}; known: {', '.join(table)}")
    module, cls = table[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_sim(name: str = "pybullet", **kwargs) -> Sim:
    return _load(BACKENDS, name, "simulator backend")(**kwargs)


def make_kinematics(name: str, urdf: str, base_position, base_orientation) -> KinematicsModel:
    return _load(KINEMATICS, name, "kinematics model")(urdf, base_position, base_orientation)


__all__ = ["Sim", "KinematicsModel", "Contact", "RenderResult", "RendererUnavailable", "make_sim",
           "make_kinematics", "BACKENDS", "KINEMATICS"]
