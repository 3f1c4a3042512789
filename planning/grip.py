"""How hard the gripper squeezes: the grip-force rules of a study, declared once (LabelConfig.grips,
a study axis like the noise conditions) and turned into newtons here for the load predictors and both
simulators alike."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from planning.choices import check_choices
from planning.quality import GRAVITY

GripMode = Literal["relative", "absolute"]


def holding_force(mass: float, friction: float, acceleration: float = 0.0) -> float:
    """Grip force (N) per finger at which two opposed pads squeezing through the centre of mass
    just carry the object's weight by friction: m (g + a) / (2 mu), with a (m/s^2) the largest
    upward acceleration of the lift. Infinite at zero friction."""
    if friction <= 0:
        return float("inf")
    return float(mass * (GRAVITY + acceleration) / (2.0 * friction))


@dataclass(frozen=True)
class GripForce:
    """The force each finger squeezes with."""

    mode: GripMode = "relative"
    """"relative": ``multiple`` times the holding force m g / (2 mu_mean) of two pads through the
    centre of mass at the noise model's mean friction (holding_force), capped at the gripper's
    rated force; "absolute": ``force`` newtons."""
    multiple: float = 1.5
    """The relative rule's multiple: 1.5 leaves a 50 % margin over the holding force at the mean
    friction, so the draw's friction decides."""
    force: float | None = None
    """The absolute rule's force, N per finger (None: the gripper's rated force)."""

    def __post_init__(self) -> None:
        check_choices(self, "grip")
        if not self.multiple > 0:
            raise ValueError(f"grip.multiple must be positive, got {self.multiple}")
        if self.force is not None and not self.force > 0:
            raise ValueError(f"grip.force must be positive (N per finger), got {self.force}")

    @property
    def name(self) -> str:
        """The condition's name in tables and reports: "1.5x" (relative), "20N" (absolute) or "rated"."""
        if self.mode == "relative":
            return f"{self.multiple:g}x"
        return "rated" if self.force is None else f"{self.force:g}N"

    @staticmethod
    def order(name: str) -> tuple[int, float]:
        """Sort key of a grip condition's name: relative multiples (ascending), then the rated force, then
        absolute forces (ascending). The first of a study's grips in this order is its main one."""
        if name.endswith("x"):
            return (0, float(name[:-1]))
        return (1, 0.0) if name == "rated" else (2, float(name[:-1]))

    def newtons(self, mass: float, friction_mean: float, rated: float) -> float:
        """The force (N per finger) on an object of ``mass`` (kg) at the noise model's mean friction,
        for a gripper rated at ``rated`` N per finger."""
        if not rated > 0:
            raise ValueError(f"the gripper's rated force must be positive, got {rated}")
        if self.mode == "absolute":
            return float(rated if self.force is None else self.force)
        return float(min(rated, self.multiple * holding_force(mass, friction_mean)))
