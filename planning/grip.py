"""How hard the gripper squeezes: the grip-force rule, declared once (LabelConfig.grip) and
turned into newtons here for the load predictors and both simulators alike."""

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

    def newtons(self, mass: float, friction_mean: float, rated: float) -> float:
        """The force (N per finger) on an object of ``mass`` (kg) at the noise model's mean friction,
        for a gripper rated at ``rated`` N per finger."""
        if not rated > 0:
            raise ValueError(f"the gripper's rated force must be positive, got {rated}")
        if self.mode == "absolute":
            return float(rated if self.force is None else self.force)
        return float(min(rated, self.multiple * holding_force(mass, friction_mean)))
