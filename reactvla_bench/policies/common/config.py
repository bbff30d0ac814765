"""What the config dataclasses of the learned policies share: JSON round-trips (tuples
restored), overrides and named presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, TypeVar

C = TypeVar("C", bound="PolicyConfig")
LR_SCHEDULES = ("cosine", "constant")


class PolicyConfig:
    """Mixin for frozen dataclasses. A subclass lists its tuple-valued fields in
    ``TUPLE_FIELDS`` so they come back as tuples from JSON."""

    TUPLE_FIELDS: tuple[str, ...] = ("cameras", "instructions", "betas")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls: type[C], data: dict[str, Any]) -> C:
        known = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
        values = dict(data)
        for name in cls.TUPLE_FIELDS:
            if values.get(name) is not None:
                values[name] = tuple(values[name])
        return cls(**values)

    def with_overrides(self: C, **overrides: Any) -> C:
        return replace(self, **overrides)  # type: ignore[type-var]


@dataclass(frozen=True)
class TrainedPolicyConfig(PolicyConfig):
    """The fields every learned policy has: those of the shared training loop
    (``policies/common/training.py``) and those the demonstrations fill in. The defaults are
    the ReactVLA and Diffusion Policy references' (AdamW lr 1e-4, betas (0.95, 0.999), weight
    decay 1e-6, 500 warm-up steps, clip 10, EMA); a policy's ``paper`` preset sets its own."""

    learning_rate: float = 1e-4
    weight_decay: float = 1e-6
    betas: tuple[float, float] = (0.95, 0.999)
    warmup_steps: int = 500
    lr_schedule: str = "cosine"  # after the warm-up: "cosine" decay to 0, or "constant"
    grad_clip: float = 10.0
    ema_decay: float = 0.999  # 0: keep the raw weights
    batch_size: int = 32
    # --- filled from the data at training time
    state_dim: int = 0
    action_dim: int = 0
    env_state_dim: int = 0
    instructions: tuple[str, ...] = ()  # the instructions seen in training
    name: str = "paper"
    extras: dict[str, Any] = field(default_factory=dict)

    LABEL = "policy"  # how errors name the config

    def __post_init__(self):
        # lists given for tuple fields (``--config-kwargs cameras=['top']``) become tuples
        for name in self.TUPLE_FIELDS:
            if isinstance(getattr(self, name, None), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        shared = [(self.lr_schedule in LR_SCHEDULES,
                   f"lr_schedule must be one of {LR_SCHEDULES}, got {self.lr_schedule!r}")]
        for ok, message in [*shared, *self.checks()]:
            if not ok:
                raise ValueError(f"{self.LABEL} config: {message}")

    def checks(self) -> list[tuple[bool, str]]:
        """(condition, message) pairs a policy's config adds; the first false one is the
        error."""
        return []


def pick_preset(presets: dict[str, C], policy: str, name: str, **overrides: Any) -> C:
    if name not in presets:
        raise ValueError(f"unknown {policy} config {name!r}; choose one of {sorted(presets)}")
    return presets[name].with_overrides(**overrides) if overrides else presets[name]
