"""The cabinet shared by ``open_drawer`` and ``put_item_in_drawer``: loading, sampling, handle
grasps, drawer state."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tasks.assets import CABINET_APPEARANCES, CabinetGeometry, cabinet_urdf
from tasks.base import Variation, gripper_quat
from tasks.robot import FINGER_LINKS, HAND_LINK
from tasks.scene import BimanualScene

# The paper's spawn area for the cabinet is 0.65 x 0.91 m (RLBench's). Two Pandas standing 0.64 m
# apart share a smaller reach at drawer-handle height, so positions are drawn from that area
# scaled by CABINET_AREA_SCALE (measured: the expert's success falls where the handle leaves the
# acting arm's reach).
PAPER_CABINET_AREA = (0.65, 0.91)
CABINET_AREA_SCALE = 0.2
CABINET_CENTRE = np.array([0.20, 0.0])
MAX_ROTATION = np.pi / 8
PROXIMITY_RANGE = 0.02   # metres above the top plate the stabilizing sensor sees a hand
DRAWERS = {"bottom": 0, "middle": 1, "top": 2}


def sample_cabinet(v: Variation, rng: np.random.Generator) -> None:
    """Rotation delta in [-pi/8, pi/8] (cabinet yaw = pi + delta, its front towards the robots):
    delta < 0 turns the front towards the LEFT arm (+y), which then acts (paper appendix)."""
    ax, ay = (a * CABINET_AREA_SCALE for a in PAPER_CABINET_AREA)
    x = CABINET_CENTRE[0] + rng.uniform(-ax / 2, ax / 2)
    y = CABINET_CENTRE[1] + rng.uniform(-ay / 2, ay / 2)
    mag = rng.uniform(0.0, MAX_ROTATION)
    v.position = (float(x), float(y))
    v.yaw = float(-mag if v.acting_arm == "left" else mag)


class Cabinet:
    def __init__(self, scene: BimanualScene, v: Variation):
        self.scene, self.sim = scene, scene.sim
        app = v.appearance if v.appearance in CABINET_APPEARANCES else "oak"
        path, self.g = cabinet_urdf(v.scale, app)
        self.yaw = np.pi + v.yaw
        self.rot = Rotation.from_euler("z", self.yaw)
        self.origin = np.array([v.position[0], v.position[1], 0.0])
        self.body = self.sim.load_urdf(path, self.origin, self.rot.as_quat(), fixed=True)
        for j in range(3):
            self.sim.disable_motor(self.body, j, friction_force=3.0)
        for i in range(3):
            scene.graspable.add((self.body, i))   # the drawer links (handles)

    @property
    def g_(self) -> CabinetGeometry:
        return self.g

    def to_world(self, p_local) -> np.ndarray:
        return self.origin + self.rot.apply(np.asarray(p_local, float))

    @property
    def front_normal(self) -> np.ndarray:
        """Unit vector out of the cabinet's front (the direction the drawers open)."""
        return self.rot.apply([1.0, 0.0, 0.0])

    def opening(self, drawer: str) -> float:
        return float(self.sim.joint_states(self.body, [DRAWERS[drawer]])[0][0])

    def handle(self, drawer: str) -> np.ndarray:
        local = np.array(self.g.handle_local(DRAWERS[drawer]))
        local[0] += self.opening(drawer)
        return self.to_world(local)

    def handle_quats(self) -> tuple[np.ndarray, np.ndarray]:
        """The two mirror horizontal grasps of the vertical handle bar: gripper z into the front,
        fingers closing horizontally (the expert keeps the one its arm reaches best)."""
        n = self.front_normal
        closing = np.array([-n[1], n[0], 0.0])
        return gripper_quat(-n, closing), gripper_quat(-n, -closing)

    def top_centre(self) -> np.ndarray:
        return self.to_world([0.0, 0.0, self.g.height])

    def stabilize_point(self, arm_base: np.ndarray) -> np.ndarray:
        """Where a stabilizing hand presses on the top plate: towards the front, on the side of
        the top nearer that arm."""
        g = self.g
        side = np.sign(self.rot.inv().apply(arm_base - self.origin)[1]) or 1.0
        return self.to_world([g.s(g.depth / 2 - 0.07), side * g.s(g.width / 2 - 0.07), g.height])

    def top_contact(self, scene: BimanualScene, arm: str) -> bool:
        """The paper's proximity sensor on the cabinet top: some link of the arm's hand (hand,
        fingers) is within PROXIMITY_RANGE of the top plate, from above. A sensor, not a contact
        test: a keyframe policy's voxel-centre targets land up to half a voxel (0.8 cm at the
        paper's crop) above the expert's press point, and a hand hovering there still holds the
        top for the task's purpose (measured: with a contact test, replaying the demos' own
        keyframes snapped to the 50^3 crop's voxel centres succeeded on 4 of 10 open_drawer
        demos, every failure a hand hovering above the top)."""
        z_top = self.g.height
        a = scene.arms[arm]
        for hl in (HAND_LINK, *FINGER_LINKS, 7):
            for c in scene.sim.closest(a.body, self.body, PROXIMITY_RANGE, link_a=hl, link_b=-1):
                local = self.rot.inv().apply(np.asarray(c[5]) - self.origin)
                over = abs(local[0]) <= self.g.s(self.g.depth / 2) and abs(local[1]) <= self.g.s(self.g.width / 2)
                if over and c[6][2] >= z_top - 0.01 and c[5][2] >= z_top - 0.005:
                    return True
        return False
