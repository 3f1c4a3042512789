"""What a planner maximises: one per-draw analytic predictor as the bandit's Bernoulli reward.

Dex-Net 1.0's planner maximises P_F, the probability of force closure under the noise. Any
per-draw verdict of ``planning.pf.evaluate_predictors`` can stand in for closure: the bandit
then estimates, and the returned grasp maximises, the probability of that verdict (the load on
the jaw-line contacts, the load on the seated pads, ...), each also in a form that asks the
open gripper to start clear of the object on the draw. The database stores the same per-draw
verdicts (planning.database), so a planner's priors are built from the predictor it maximises.

An objective is named as the report names its predictor (``experiments.report.analysis``):
``fc_paper`` (the paper's), ``fc_literal``, ``fc_two_sided``, ``fc_coupled``, ``load``,
``pads_seated``, ``pads``, and any of them with ``_clear``. Per-draw verdicts are passed as
arrays named as the columns of ``draws.parquet`` (``closure``, ``closure_coupled``,
``load_held``, ``pad_seated``, ``pads_held``, ``gripper_clear``, ...), the names the database
stores them under too.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from planning.approach import JawGeometry
from planning.grasp import GraspSet
from planning.mesh import PreparedObject
from planning.noise import Draws
from planning.pf import DrawPredictions, PredictorConfig, evaluate_predictors, gripper_clearance

# The per-draw column the gripper-clearance forms add (``planning.pf.gripper_clearance``).
CLEAR_COLUMN = "gripper_clear"


@dataclass(frozen=True)
class Objective:
    """A planner's reward: the per-draw verdict ``column`` (a draws.parquet column), and, when
    ``clear``, also the open gripper starting clear of the object on that draw."""

    name: str
    label: str
    column: str
    clear: bool = False

    @property
    def columns(self) -> tuple[str, ...]:
        """The per-draw columns the verdict reads."""
        return (self.column, CLEAR_COLUMN) if self.clear else (self.column,)

    @property
    def grip_dependent(self) -> bool:
        """Whether the verdict depends on how hard the gripper squeezes (the load predictors)."""
        return self.column in ("load_held", "pads_held")

    def outcomes(self, columns: Mapping[str, np.ndarray]) -> np.ndarray:
        """The verdict (K, M) bool from per-draw columns (K, M) named as draws.parquet's. Raises
        KeyError naming a missing column."""
        missing = [c for c in self.columns if c not in columns]
        if missing:
            raise KeyError(f"objective {self.name!r} needs the per-draw column(s) {', '.join(missing)}")
        verdict = np.asarray(columns[self.column], dtype=bool)
        return verdict & np.asarray(columns[CLEAR_COLUMN], dtype=bool) if self.clear else verdict


_BASE = (
    Objective("fc_paper", "force closure (paper soft finger)", "closure"),
    Objective("fc_literal", "force closure, literal torsion sign", "closure_paper_literal"),
    Objective("fc_two_sided", "force closure, two-sided torsion", "closure_two_sided"),
    Objective("fc_coupled", "force closure, bounded torsion", "closure_coupled"),
    Objective("load", "load carried by the jaw-line contacts", "load_held"),
    Objective("pads_seated", "object seats on the flat pads", "pad_seated"),
    Objective("pads", "load carried by the seated pads", "pads_held"),
)
OBJECTIVES: dict[str, Objective] = {o.name: o for o in _BASE} | {
    f"{o.name}_clear": dataclasses.replace(o, name=f"{o.name}_clear", label=f"{o.label} + gripper clear", clear=True)
    for o in _BASE}
OBJECTIVE_NAMES: tuple[str, ...] = tuple(OBJECTIVES)
# Dex-Net 1.0's objective, the default everywhere.
DEFAULT_OBJECTIVE = "fc_paper"
# The closure column of each soft-finger model (planning.quality.SOFT_FINGER_MODELS).
_CLOSURE_COLUMNS = {"paper": "closure", "paper_literal": "closure_paper_literal", "two_sided": "closure_two_sided",
                    "coupled": "closure_coupled"}


def objective(name: str) -> Objective:
    """The objective called ``name``. Raises ValueError naming the choices."""
    if name not in OBJECTIVES:
        raise ValueError(f"unknown objective {name!r}; choose one of {', '.join(OBJECTIVE_NAMES)}")
    return OBJECTIVES[name]


def check_objectives(names, where: str) -> tuple[str, ...]:
    """names as a tuple of distinct objective names. Raises ValueError naming the key ``where``."""
    names = tuple(names)
    unknown = [n for n in names if n not in OBJECTIVES]
    if unknown or len(set(names)) != len(names):
        raise ValueError(f"{where} must be distinct names of {', '.join(OBJECTIVE_NAMES)}, got {list(names)}")
    return names


def predictor_columns(predictions: DrawPredictions, gripper_clear: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The per-draw verdicts (K, M) of an evaluate_predictors call, named as draws.parquet's columns
    (the paper's closure is ``closure``); gripper_clear (K, M), if given, as ``gripper_clear``."""
    cols = {_CLOSURE_COLUMNS[m]: v for m, v in predictions.closure.items()}
    if predictions.load_held is not None:
        cols["load_held"] = predictions.load_held
    if predictions.pad_seated is not None:
        cols |= {"pad_seated": predictions.pad_seated, "pads_held": predictions.pads_held}
    if gripper_clear is not None:
        cols[CLEAR_COLUMN] = np.asarray(gripper_clear, dtype=bool)
    return cols


def predictors_for(objective: Objective, config: PredictorConfig) -> PredictorConfig:
    """``config`` reduced to what ``objective``'s verdict needs (one closure model, the load or the
    pads only when asked, no epsilon): the same verdicts, computed without the rest."""
    model = next((m for m, c in _CLOSURE_COLUMNS.items() if c == objective.column), "paper")
    return dataclasses.replace(config, soft_fingers=(model,), load=objective.column == "load_held",
                               pads=objective.column in ("pad_seated", "pads_held"), epsilon_draws=0)


def evaluate_objective(obj: PreparedObject, grasps: GraspSet, draws: Draws, objective: Objective,
                       config: PredictorConfig, jaws: JawGeometry | None = None,
                       object_world: np.ndarray | None = None) -> np.ndarray:
    """The objective's verdict (K, M) bool for K grasps under draws (K, M): the predictor of
    ``planning.pf.evaluate_predictors`` at ``config`` (its grip force, contacts, jaws), and for a
    clearance form the open gripper's clearance (``planning.pf.gripper_clearance`` with ``jaws``,
    default config.jaws). object_world (K, 3, 3): the object's nominal orientation in the world
    (None: z up), as evaluate_predictors takes it. Only what the verdict needs is computed."""
    pred = evaluate_predictors(obj, grasps, draws, predictors_for(objective, config), object_world=object_world)
    clear = gripper_clearance(obj, grasps, draws, jaws or config.jaws) if objective.clear else None
    return objective.outcomes(predictor_columns(pred, clear))
