"""The perturbation model (Section III-B) and its seeded draws, shared by the analytic side and the simulators.

A draw perturbs three things:

* the object pose, T_obj = exp(xi) with xi = (rho, phi) in R^6,
  rho ~ N(0, sigma_t^2 I3) (m), phi ~ N(0, sigma_r^2 I3) (rad); the object
  sits at T_obj in the frame where it nominally sits at the identity;
* the gripper pose, G' = G exp(nu) with nu distributed like xi, i.e. the
  perturbation acts in the gripper's own frame about the grasp centre;
* the friction coefficient, gamma = max(0, mu + sigma_mu z), z ~ N(0, 1).

All sigmas are standard deviations. (The original Dex-Net code passed
variances where scipy expects standard deviations; we do not.)

The default model is Dex-Net 1.0's (5 mm and 0.1 rad for the object and the
gripper alike, friction 0.5 +- 0.1), set for household objects some 5-30 cm
across. On a small object it is large: 5 mm is a fifth of a 25 mm part, and
the jaws then miss it in many draws. ``NoiseModel.too_large_for`` says so;
the label warns and notes it on the object, and a robot's measured noise
belongs in ``label.noise``.

Common random numbers: draw i of grasp k on object o is a pure function of
(seed, o, k, i). A counter-based generator (Philox) keyed by (seed, o, k)
is positioned at counter 4 i, and each draw consumes exactly 16 uniform
numbers, so any draw can be produced on its own, in any order, on any machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtri
from scipy.spatial.transform import Rotation

NOISE_CONDITIONS = ("full", "pose_only", "friction_only", "none")
# Philox4x64 yields 4 words per counter step; a draw takes 4 steps (16 words, 13 used).
_WORDS_PER_DRAW = 16
_COUNTER_STEPS_PER_DRAW = 4


@dataclass(frozen=True)
class NoiseModel:
    """Standard deviations of the three perturbations (m, rad) and the friction mean."""

    object_translation: float = 0.005
    object_rotation: float = 0.1
    gripper_translation: float = 0.005
    gripper_rotation: float = 0.1
    friction_mean: float = 0.5
    friction_std: float = 0.1

    def __post_init__(self) -> None:
        for name in ("object_translation", "object_rotation", "gripper_translation",
                     "gripper_rotation", "friction_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")
        if self.friction_mean < 0:
            raise ValueError(f"friction_mean must be non-negative, got {self.friction_mean}")

    def too_large_for(self, smallest_extent: float, pad_width: float) -> str:
        """Why this model's pose noise is large against an object whose smallest side is ``smallest_extent``
        and a pad ``pad_width`` wide (m): a translation noise (the object's or the gripper's) over a fifth of
        the side or a quarter of the pad's width ("" when it is not)."""
        sigma = max(self.object_translation, self.gripper_translation)
        for size, share, what in ((smallest_extent, 5, "a fifth of the object's smallest side"),
                                  (pad_width, 4, "a quarter of the pad's width")):
            if sigma > size / share:
                return (f"the pose noise ({sigma * 1e3:.3g} mm of translation) is over {what} ({size * 1e3:.3g} mm): "
                        "the draws test the placement more than the grasp; give the noise you measured "
                        "(label.noise.*)")
        return ""

    def scaled(self, factor: float) -> "NoiseModel":
        """The same model with every standard deviation multiplied by factor."""
        return NoiseModel(self.object_translation * factor, self.object_rotation * factor,
                          self.gripper_translation * factor, self.gripper_rotation * factor,
                          self.friction_mean, self.friction_std * factor)

    def condition(self, name: str) -> "NoiseModel":
        """The model with only some of its perturbations (NOISE_CONDITIONS): "full" (all of them),
        "pose_only" (object and gripper pose, friction fixed at its mean), "friction_only"
        (friction only, poses exact) or "none" (the nominal grasp at the mean friction). The
        draws of every condition come from the same random numbers, so they pair up draw by draw."""
        if name == "full":
            return self
        if name == "pose_only":
            return dataclasses.replace(self, friction_std=0.0)
        if name == "friction_only":
            return dataclasses.replace(self, object_translation=0.0, object_rotation=0.0,
                                       gripper_translation=0.0, gripper_rotation=0.0)
        if name == "none":
            return self.scaled(0.0)
        raise ValueError(f"unknown noise condition {name!r} (expected one of {', '.join(NOISE_CONDITIONS)})")


@dataclass(frozen=True)
class Draws:
    """A batch of draws with a common leading shape S.

    object_twist, gripper_twist: (*S, 6) as (translation, rotation vector);
    object_pose, gripper_offset: (*S, 4, 4) their exponentials; friction: (*S,).
    """

    object_twist: np.ndarray
    gripper_twist: np.ndarray
    object_pose: np.ndarray
    gripper_offset: np.ndarray
    friction: np.ndarray

    @property
    def shape(self) -> tuple[int, ...]:
        return self.friction.shape


def object_key(seed: int, object_id: str, grasp_id: int) -> np.ndarray:
    """The 128-bit Philox key (2,) uint64 of one (seed, object, grasp) stream."""
    digest = hashlib.blake2b(f"{int(seed)}\x1f{object_id}\x1f{int(grasp_id)}".encode(), digest_size=16).digest()
    return np.frombuffer(digest, dtype=np.uint64).copy()


def stream_seed(seed: int, *parts) -> int:
    """A 63-bit seed for a named random stream (e.g. the sampler of one object), from the run seed."""
    text = "\x1f".join([str(int(seed)), *map(str, parts)])
    return int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "little") >> 1


def _uniforms(seed: int, object_id: str, grasp_id: int, first_draw: int, count: int) -> np.ndarray:
    """Uniforms (count, 16) in the open interval (0, 1) for draws first_draw .. first_draw + count - 1."""
    gen = np.random.Philox(key=object_key(seed, object_id, grasp_id),
                           counter=_COUNTER_STEPS_PER_DRAW * int(first_draw))
    raw = gen.random_raw(_WORDS_PER_DRAW * count).reshape(count, _WORDS_PER_DRAW)
    return ((raw >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0 ** -53


def se3_exp(twist: np.ndarray) -> np.ndarray:
    """Exponential map (..., 4, 4) of twists (..., 6) = (rho, phi): R = exp([phi]), t = J(phi) rho,
    with J the left Jacobian of SO(3) (Barfoot)."""
    twist = np.asarray(twist, dtype=float)
    rho, phi = twist[..., :3], twist[..., 3:]
    flat_phi = phi.reshape(-1, 3)
    rot = Rotation.from_rotvec(flat_phi).as_matrix().reshape(*phi.shape[:-1], 3, 3)
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    k = np.zeros((*phi.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2] = -phi[..., 2], phi[..., 1]
    k[..., 1, 0], k[..., 1, 2] = phi[..., 2], -phi[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -phi[..., 1], phi[..., 0]
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe ** 2)
    b = np.where(small, 1.0 / 6.0, (safe - np.sin(safe)) / safe ** 3)
    jac = np.eye(3) + a * k + b * (k @ k)
    out = np.zeros((*phi.shape[:-1], 4, 4))
    out[..., :3, :3] = rot
    out[..., :3, 3] = np.einsum("...ij,...j->...i", jac, rho)
    out[..., 3, 3] = 1.0
    return out


def draws_for_grasps(model: NoiseModel, seed: int, object_id: str, grasp_ids, draw_ids) -> Draws:
    """Draws (K, M) for grasps grasp_ids (K,) and draw indices draw_ids (M,) of one object.

    Each grasp's draws are generated from its own stream; contiguous draw
    ranges are read in one call.
    """
    grasp_ids = np.atleast_1d(np.asarray(grasp_ids, dtype=np.int64))
    draw_ids = np.atleast_1d(np.asarray(draw_ids, dtype=np.int64))
    if draw_ids.size and draw_ids.min() < 0:
        raise ValueError("draw indices must be non-negative")
    k, m = len(grasp_ids), len(draw_ids)
    u = np.empty((k, m, _WORDS_PER_DRAW))
    contiguous = m > 0 and np.array_equal(draw_ids, np.arange(draw_ids[0], draw_ids[0] + m))
    for row, g in enumerate(grasp_ids):
        if contiguous:
            u[row] = _uniforms(seed, object_id, int(g), int(draw_ids[0]), m)
        else:
            for col, i in enumerate(draw_ids):
                u[row, col] = _uniforms(seed, object_id, int(g), int(i), 1)[0]
    return _draws_from_uniforms(model, u)


def _draws_from_uniforms(model: NoiseModel, u: np.ndarray) -> Draws:
    z = ndtri(u[..., :13])
    obj_sigma = np.array([model.object_translation] * 3 + [model.object_rotation] * 3)
    grip_sigma = np.array([model.gripper_translation] * 3 + [model.gripper_rotation] * 3)
    obj_twist = z[..., 0:6] * obj_sigma
    grip_twist = z[..., 6:12] * grip_sigma
    friction = np.maximum(0.0, model.friction_mean + model.friction_std * z[..., 12])
    return Draws(obj_twist, grip_twist, se3_exp(obj_twist), se3_exp(grip_twist), friction)


def nominal_draws(model: NoiseModel, shape: tuple[int, ...]) -> Draws:
    """Draws of the given shape with no perturbation and the mean friction."""
    zero = np.zeros((*shape, 6))
    eye = np.broadcast_to(np.eye(4), (*shape, 4, 4)).copy()
    return Draws(zero, zero.copy(), eye, eye.copy(), np.full(shape, model.friction_mean))


def perturbed_grasp_in_object(grasp_poses: np.ndarray, draws: Draws) -> np.ndarray:
    """The gripper frame relative to the perturbed object, (K, M, 4, 4).

    grasp_poses: (K, 4, 4) nominal gripper frames in the object frame;
    draws: shape (K, M). Returns T_obj^-1 G exp(nu).
    """
    obj = draws.object_pose
    inv = np.zeros_like(obj)
    rt = np.swapaxes(obj[..., :3, :3], -1, -2)
    inv[..., :3, :3] = rt
    inv[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, obj[..., :3, 3])
    inv[..., 3, 3] = 1.0
    return inv @ grasp_poses[:, None] @ draws.gripper_offset
