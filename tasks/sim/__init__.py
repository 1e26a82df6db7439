"""The simulator backend interface. Tasks and the scene talk to a ``Sim``; PyBullet implements it.

SAPIEN 3 is the planned second backend: on CPU it simulates, but it renders only through Vulkan
(a GPU or Mesa lavapipe >= 25), so it is not built here yet.
"""
from tasks.sim.base import Sim
from tasks.sim.pybullet_sim import PyBulletSim

BACKENDS = {"pybullet": PyBulletSim}


def make_sim(name: str = "pybullet", **kwargs) -> Sim:
    if name not in BACKENDS:
        raise ValueError(f"unknown simulator backend {name!r}; known: {', '.join(BACKENDS)}")
    return BACKENDS[name](**kwargs)


__all__ = ["Sim", "PyBulletSim", "make_sim", "BACKENDS"]
