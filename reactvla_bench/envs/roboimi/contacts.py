"""Order-free queries over MuJoCo's contact array.

MuJoCo lists a contact as ``(geom1, geom2)`` in an order fixed by geom ids, not by meaning.
A reward that tests ``(finger, box)`` but not ``(box, finger)`` silently misses contacts; the
ReactVLA paper (Appendix, "Staged reward in Object Transfer") notes its original
implementation had exactly that sensitivity. Every query here ignores the order.
"""

from __future__ import annotations

from collections.abc import Iterable

import mujoco


class ContactPairs:
    """The set of geom pairs in contact at one instant, unordered."""

    __slots__ = ("pairs",)

    def __init__(self, pairs: Iterable[tuple[int, int]]):
        self.pairs = [(int(a), int(b)) for a, b in pairs]

    @classmethod
    def from_data(cls, data: mujoco.MjData) -> ContactPairs:
        """The contacts MuJoCo found in the last collision pass (``data.contact``)."""
        return cls(data.contact.geom[: data.ncon].tolist())

    @classmethod
    def from_names(cls, model: mujoco.MjModel, pairs: Iterable[tuple[str, str]]) -> ContactPairs:
        """Contacts named by geom, for hand-built situations in tests and tools."""
        return cls((model.geom(a).id, model.geom(b).id) for a, b in pairs)

    def touching(self, group_a: frozenset[int], group_b: frozenset[int]) -> bool:
        """True if any geom of ``group_a`` touches any geom of ``group_b``, in either order."""
        return any(
            (a in group_a and b in group_b) or (a in group_b and b in group_a)
            for a, b in self.pairs
        )

    def __len__(self) -> int:
        return len(self.pairs)


def geoms_of_body(model: mujoco.MjModel, body_name: str) -> frozenset[int]:
    """Ids of the collision-enabled geoms of ``body_name`` and all bodies below it."""
    root = model.body(body_name).id
    ids = set()
    for geom_id in range(model.ngeom):
        if model.geom_contype[geom_id] == 0 and model.geom_conaffinity[geom_id] == 0:
            continue  # visual only: never in a contact
        body = model.geom_bodyid[geom_id]
        while body != 0 and body != root:
            body = model.body_parentid[body]
        if body == root:
            ids.add(geom_id)
    return frozenset(ids)


def geom_ids(model: mujoco.MjModel, *names: str) -> frozenset[int]:
    """Ids of the named geoms."""
    return frozenset(model.geom(name).id for name in names)
