"""Object Transfer: the right arm lifts a block and hands it to the left arm."""

from __future__ import annotations

import mujoco

from .contacts import ContactPairs
from .task import PlacementRange, Task


class TransferTask(Task):
    """Staged reward of the ReactVLA paper (Appendix, "Staged reward in Object Transfer").

    Stages are tested in order and each one that holds overwrites the last, so the reward is
    the highest stage reached at this step (at most 4):

    1. the right gripper grasps the box (both pads) and does not touch the table;
    2. the right gripper grasps the box and the box is airborne;
    3. the left gripper touches the box while the box is airborne;
    4. the left gripper grasps the box (both pads) and the box is airborne.

    Where the paper says only "left contacts box" for stage 3 we also require the box to be
    airborne: otherwise poking the box on the table with the left hand scores 3 per step for
    the whole episode without any hand-over.

    v1: the airborne rule of ``Task`` (a gripper holds the box), and stage 3's contact is a
    left finger, not the palm or the wrist: a box balanced on the left hand scores nothing.
    """

    name = "transfer"
    xml_file = "transfer.xml"
    instruction = "pick up the red box with the right arm and hand it over to the left arm"
    max_reward = 4.0
    objects = ("red_box",)
    placements = {"red_box": PlacementRange(x=(0.15, 0.30), y=(-0.12, 0.12))}

    def __init__(self, model: mujoco.MjModel, version: int = 0):
        super().__init__(model, version)
        self.box = self.object_geoms["red_box"]

    def reward(self, contacts: ContactPairs, data: mujoco.MjData) -> tuple[float, dict[str, int]]:
        right_grasps = self.right.grasps(contacts, self.box)
        airborne = self.airborne(contacts, data, "red_box")
        stage = 0
        if right_grasps and not self.right.touches(contacts, self.support):
            stage = 1
        if right_grasps and airborne:
            stage = 2
        left_contact = (self.left.touches if self.version == 0 else self.left.fingers_touch)
        if airborne and left_contact(contacts, self.box):
            stage = 3
        if airborne and self.left.grasps(contacts, self.box):
            stage = 4
        return float(stage), {"stage": stage}
