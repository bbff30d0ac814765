"""Peg-in-Socket: the right arm inserts a peg into a socket held in the air by the left arm."""

from __future__ import annotations

import mujoco

from .contacts import ContactPairs, geom_ids
from .task import PlacementRange, Task


class PegSocketTask(Task):
    """Additive contact reward of the ReactVLA paper (Appendix, "Additive reward in Peg-in-Socket").

    ``r_t = I(left gripper contacts socket) + I(right gripper contacts peg)
    + I(socket airborne) + I(peg airborne) + I(peg contacts the socket's internal pin)``,
    at most 5 per control step.

    v0 counts any geom of the hand as a gripper contact, so a palm push scores; v1 counts
    a grasp (both finger pads), so the brush of one finger or a push never does. The term
    names stay the paper's in both versions (``Task`` has the airborne rule of each).
    """

    name = "peg_socket"
    xml_file = "peg_socket.xml"
    xml_files = {1: "peg_socket_v1.xml"}  # v1: a 3 mm radial clearance (v0: 5 mm)
    instruction = "insert the red peg into the blue socket"
    max_reward = 5.0
    objects = ("red_peg", "blue_socket")
    placements = {
        # Peg on the right arm's side, socket on the left arm's side; both well inside
        # each arm's reach (bases at x = +-0.7).
        "red_peg": PlacementRange(x=(0.15, 0.30), y=(-0.12, 0.12)),
        "blue_socket": PlacementRange(x=(-0.30, -0.15), y=(-0.12, 0.12)),
    }

    def __init__(self, model: mujoco.MjModel, version: int = 0):
        super().__init__(model, version)
        self.peg = self.object_geoms["red_peg"]
        self.socket = self.object_geoms["blue_socket"]
        self.pin = geom_ids(model, "pin")

    def peg_touches_pin(self, contacts: ContactPairs) -> bool:
        return contacts.touching(self.peg, self.pin)

    def reward(self, contacts: ContactPairs, data: mujoco.MjData) -> tuple[float, dict[str, int]]:
        contact = (lambda hand, target: hand.touches(contacts, target)) if self.version == 0 \
            else (lambda hand, target: hand.grasps(contacts, target))
        terms = {
            "left_contacts_socket": int(contact(self.left, self.socket)),
            "right_contacts_peg": int(contact(self.right, self.peg)),
            "socket_airborne": int(self.airborne(contacts, data, "blue_socket")),
            "peg_airborne": int(self.airborne(contacts, data, "red_peg")),
            "peg_contacts_pin": int(self.peg_touches_pin(contacts)),
        }
        return float(sum(terms.values())), terms
