"""Every table dexsim writes: its name, key, and each column's type, unit, frame and meaning.

Writers build their tables through ``TableSpec.table(columns)``, which refuses a missing or
unexpected column and casts each to its declared type, so a table on disk always has
exactly the columns documented here. Readers use ``read(folder, spec)``. docs/formats.md is
generated from this module (``python -m experiments.run.schema > docs/formats.md``) and a test
checks that it is up to date.

Units are SI; "principal" is the object's principal frame (planning.mesh): origin at the
bounding-box centre, z along the first principal axis; "palm" is the gripper frame
(x the closing axis, z the approach).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from experiments.run.store import RunFolderError

_TYPES = {"string": pa.string(), "int64": pa.int64(), "int8": pa.int8(), "float64": pa.float64(),
          "bool": pa.bool_()}


@dataclass(frozen=True)
class Column:
    """One column: name, type (a key of _TYPES), unit ("" for none), frame ("" for none), meaning."""

    name: str
    type: str
    unit: str = ""
    frame: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise ValueError(f"column {self.name}: unknown type {self.type!r}")


@dataclass(frozen=True)
class TableSpec:
    """A table: its file name (without .parquet), what one row is, its key columns, its columns."""

    name: str
    row: str
    key: tuple[str, ...]
    columns: tuple[Column, ...]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.columns]

    @property
    def arrow_schema(self) -> pa.Schema:
        return pa.schema([pa.field(c.name, _TYPES[c.type]) for c in self.columns])

    def table(self, data: dict) -> pa.Table:
        """A pyarrow table of exactly this spec's columns (in its order) from ``data``
        (name -> sequence or array); NaN/None become nulls only where the type needs it."""
        missing = [n for n in self.names if n not in data]
        extra = sorted(set(data) - set(self.names))
        if missing or extra:
            raise ValueError(f"table {self.name}: " + "; ".join(
                ([f"missing columns {missing}"] if missing else []) + ([f"unexpected columns {extra}"] if extra else [])))
        arrays = []
        for c in self.columns:
            values = data[c.name]
            if isinstance(values, (pa.Array, pa.ChunkedArray)):
                arrays.append(values.cast(_TYPES[c.type]))
            else:
                arrays.append(pa.array(_plain_values(values, c.type), type=_TYPES[c.type], from_pandas=True))
        return pa.Table.from_arrays(arrays, schema=self.arrow_schema)

    def from_frame(self, df: pd.DataFrame) -> pa.Table:
        return self.table({n: df[n].to_numpy() for n in self.names})

    def empty(self) -> pa.Table:
        return self.arrow_schema.empty_table()


def _plain_values(values, type_name: str):
    if type_name == "string":
        return [None if v is None or (isinstance(v, float) and v != v) else str(v) for v in values]
    return values


def read(folder: str | Path, spec: TableSpec, required: bool = True) -> pd.DataFrame:
    """The table ``spec`` of a run folder as a DataFrame (an empty one with the right columns
    when the file is absent and not required). Raises RunFolderError when a required table is
    missing."""
    path = Path(folder) / f"{spec.name}.parquet"
    if not path.is_file():
        if required:
            raise RunFolderError(f"{folder}: no {spec.name}.parquet ({spec.row}); has the stage that writes it run?")
        return spec.empty().to_pandas()
    return pq.read_table(path).to_pandas()


def _xyz(prefix: str, type_: str, unit: str, frame: str, doc: str) -> tuple[Column, ...]:
    return tuple(Column(f"{prefix}_{c}", type_, unit, frame, f"{doc} ({c})") for c in "xyz")


def _twist(prefix: str, doc: str) -> tuple[Column, ...]:
    return (tuple(Column(f"{prefix}_t{c}", "float64", "m", "", f"{doc}: translation {c}") for c in "xyz")
            + tuple(Column(f"{prefix}_r{c}", "float64", "rad", "", f"{doc}: rotation vector {c}") for c in "xyz"))


OBJECT = Column("object", "string", doc="the object's unique name in the run")
GRASP_ID = Column("grasp_id", "int64", doc="0..K-1; with the run seed and the object it keys the noise draws")
DRAW = Column("draw", "int64", doc="draw index i: draw i of a grasp is a pure function of (seed, object, grasp_id, i)")
NOISE = Column("noise", "string", doc='noise condition of the draws: "full" (the configured noise model), "pose_only", '
                                      '"friction_only" or "none"; all from the same random numbers')
GRIP = Column("grip", "string", doc='grip condition: how hard each finger squeezes, "1.5x" (that multiple of the '
                                    'holding force m g / (2 mu_mean), capped at the rated force), "rated" (the '
                                    'gripper\'s rated force) or "20N"; the same draws under every grip')
SUPPORT = Column("support", "string", doc='what holds the object before the grasp: "none" (floating, Dex-Net 1.0) '
                                          'or "table" (resting in its stable pose, gravity on throughout)')
# A label condition: the draws' noise, the grip force and the support; every table keyed by draws has all three.
LABEL_CONDITION = (NOISE, GRIP, SUPPORT)
LABEL_KEY = ("noise", "grip", "support")
CONDITION = (Column("engine", "string", doc='"mujoco" or "pybullet"'),
             Column("variant", "string", doc='contact-settings variant ("default" or a configured name)'),
             Column("protocol", "string", doc='"lift", "shake" or "pull"'))
OUTCOME_COUNTS = tuple(Column(f"n_{o}", "int64", doc=f"trials with outcome {o}")
                       for o in ("held", "dropped", "missed", "start_in_collision", "unstable"))

OBJECTS = TableSpec("objects", "one per input object, unusable ones included", ("object",), (
    OBJECT,
    Column("source", "string", doc="the input file"),
    Column("category", "string", doc="from the manifest, or empty"),
    Column("status", "string", doc='"ok" or "error"'),
    Column("reason", "string", doc="one line, why the object could not be used (empty when ok)"),
    Column("source_sha256", "string", doc="sha256 of the input file (for a robot file: of it and every mesh it "
                                          "names; empty: no such file), compared with the file on every rerun"),
    Column("grasps_sha256", "string", doc="sha256 of the grasps file whose grasps were labelled (empty: sampled)"),
    Column("units", "string", doc='the unit the file was read in: "m", "cm", "mm" or "inch" (see below)'),
    Column("units_how", "string", doc='how: "declared" (by the format), "given" (--units, a manifest) or "detected"'),
    Column("scale", "float64", doc="factor from file units to metres, including any requested rescale"),
    Column("faces", "int64", doc="triangles after cleaning"),
    Column("watertight", "bool", doc="the cleaned mesh is closed"),
    Column("mass_method", "string", doc='"mesh" (closed mesh, exact) or "sdf-grid" (integrated over the SDF grid)'),
    Column("volume", "float64", "m^3"),
    Column("mass", "float64", "kg", doc="a uniform solid of the object's shape (density x volume)"),
    Column("density", "float64", "kg/m^3", doc="the density the mass assumes"),
    Column("mass_from", "string", doc='where mass and density come from: "default" (prepare.density, 1000 kg/m^3: '
                                      'a solid of about water\'s density), "file" (an MJCF geom density or mass, a '
                                      'URDF or MJCF <inertial> mass) or "given" (a manifest\'s density or mass, '
                                      '--density, --mass)'),
    *_xyz("extent", "float64", "m", "principal", "bounding-box side"),
    *_xyz("com", "float64", "m", "principal", "centre of mass"),
    Column("n_grasps", "int64", doc="candidate grasps"),
    Column("pf_mean", "float64", doc="mean P_F over the candidates"),
    Column("pf_max", "float64", doc="largest P_F among the candidates"),
    Column("notes", "string", doc="what preprocessing did that a user should know, '; '-separated"),
    *(Column(f"stable_q{c}", "float64", frame="world", doc=("the object's most probable stable pose on a table: "
                                                           "a unit quaternion (w, x, y, z) of the principal frame "
                                                           "in the world, z up (planning.support)")
              if c == "w" else "") for c in "wxyz"),
    Column("stable_probability", "float64", doc="the probability of landing in that pose when dropped at random"),
))

GRASPS = TableSpec("grasps", "one per candidate grasp of every usable object", ("object", "grasp_id"), (
    OBJECT, GRASP_ID,
    *_xyz("center", "float64", "m", "principal", "grasp centre"),
    *_xyz("axis", "float64", "", "principal", "unit closing axis; jaw 1 starts at centre - width/2 axis"),
    *_xyz("approach", "float64", "", "principal", "unit approach, orthogonal to the axis; the fingers point along it"),
    Column("width", "float64", "m", doc="the gripper's opening the grasp was planned for"),
    Column("nominal_contact", "string", doc='jaw closing at the nominal pose: "ok", "missed", "start_inside"'),
    *_xyz("contact1", "float64", "m", "principal", "jaw 1 contact at the nominal pose (NaN unless ok; "
                                                    "the label's contact method)"),
    *_xyz("contact2", "float64", "m", "principal", "jaw 2 contact at the nominal pose"),
    *_xyz("normal1", "float64", "", "principal", "unit inward surface normal at contact 1"),
    *_xyz("normal2", "float64", "", "principal", "unit inward surface normal at contact 2"),
    Column("pf", "float64", doc="P_F: fraction of the label draws in force closure"),
    Column("pf_ci_low", "float64", doc="Wilson score interval of P_F at the label config's confidence"),
    Column("pf_ci_high", "float64"),
    Column("n_draws", "int64", doc="label draws per grasp (N)"),
    Column("n_missed", "int64", doc="draws whose jaws closed on nothing"),
    Column("n_start_inside", "int64", doc="draws where a jaw started inside the object"),
    Column("epsilon", "float64", doc="Ferrari-Canny L1 with bounded torsion ((2/3) mu a) at the nominal contacts "
                                     "and the mean friction, torques divided by the object's largest com-to-surface "
                                     "distance"),
    Column("pf_clear", "float64", doc="fraction of draws in force closure with the open gripper clear of the object "
                                      "(NaN when the clearance check is off)"),
    Column("n_collision", "int64", doc="draws where the open gripper started inside the object (-1: not checked)"),
    Column("selected", "bool", doc="chosen for simulation by the selection stage (false when none ran)"),
    *(Column(f"world_q{c}", "float64", frame="world", doc=("the object's orientation in the world when the grasp is "
                                                          "tried, a unit quaternion (w, x, y, z) of the principal "
                                                          "frame: from a grasps file's object poses, else 1, 0, 0, 0 "
                                                          "(z up); gravity and the lift are along world z")
              if c == "w" else "") for c in "wxyz"),
    Column("real_trials", "int64", doc="real robot trials of this grasp in its grasps file (0: none)"),
    Column("real_successes", "float64", doc="how many of them held (a success rate times its trials)"),
))

# Every analytic predictor's verdict on one draw (planning.pf.evaluate_predictors); null where
# the predictor was switched off. The draws table holds them, and trials carry the same draw's.
DRAW_PREDICTORS = (
    Column("closure_paper_literal", "bool", doc="force closure, the paper's torsion term with its literal sign [0, -n]"),
    Column("closure_two_sided", "bool", doc="force closure with torsion of either sign, unbounded"),
    Column("closure_coupled", "bool", doc="force closure with torsion bounded by the normal force ((2/3) mu a)"),
    Column("load_held", "bool", doc="the jaw-line contacts carry the load (weight and lift, in the draw's pose) "
                                    "with the grip force"),
    Column("pad_contact", "string", doc='both flat pads touch the object: "ok", "missed", "start_inside"'),
    Column("pad_seated", "bool", doc="the free object seats on both pads (the pads' force closure)"),
    Column("pad_tilt", "float64", "rad", doc="how far seating turns the object (NaN where not seated)"),
    Column("pads_held", "bool", doc="the seated pads carry the load with the grip force"),
    Column("epsilon", "float64", doc="Ferrari-Canny epsilon with bounded torsion at the draw's contacts "
                                     "(unitless; NaN: not evaluated)"),
)

DRAWS = TableSpec("draws", "one per (grasp, label condition, label draw): the analytic label of every draw",
                  ("object", "grasp_id", *LABEL_KEY, "draw"), (
    OBJECT, GRASP_ID, *LABEL_CONDITION, DRAW,
    Column("friction", "float64", doc="the draw's friction coefficient"),
    Column("contact", "string", doc='jaw closing under the draw: "ok", "missed", "start_inside"'),
    Column("closure", "bool", doc="analytic force closure under the draw, the paper's soft finger (P_F's draws)"),
    Column("gripper_clear", "bool", doc="the open gripper starts clear of the perturbed object and its approach "
                                        "path is clear (null: not checked)"),
    *DRAW_PREDICTORS,
))

_PF_MODELS = (("paper_literal", "force closure, the paper's literal torsion sign"),
              ("two_sided", "force closure, torsion of either sign"),
              ("coupled", "force closure, torsion bounded by the normal force"),
              ("load", "the jaw-line contacts carry the load with the grip force"),
              ("pads_closure", "the object seats on both flat pads"),
              ("pads", "the seated pads carry the load"))
GRASP_PREDICTORS = tuple(Column(f"pf_{name}", "float64", doc=f"fraction of the draws where {doc}")
                         for name, doc in _PF_MODELS) + tuple(
    Column(f"pf_{name}_clear", "float64", doc="the same, with the gripper clear") for name, _ in _PF_MODELS) + (
    Column("epsilon_robust", "float64", doc="mean bounded-torsion Ferrari-Canny epsilon over the draws (0 without "
                                            "closure; unitless)"),)

PREDICTIONS = TableSpec("predictions", "one per (grasp, label condition): every analytic predictor over the N label "
                                       "draws", ("object", "grasp_id", *LABEL_KEY), (
    OBJECT, GRASP_ID, *LABEL_CONDITION,
    Column("n_draws", "int64", doc="label draws (N)"),
    Column("pf", "float64", doc="P_F: fraction of the draws in force closure (the paper's soft finger)"),
    Column("pf_ci_low", "float64", doc="Wilson score interval of P_F"),
    Column("pf_ci_high", "float64"),
    Column("p_clear", "float64", doc="fraction of the draws where the open gripper starts clear of the object "
                                     "(clearance alone; NaN: not checked)"),
    Column("pf_clear", "float64", doc="fraction of the draws in force closure with the gripper clear"),
    *GRASP_PREDICTORS,
))

SELECTION = TableSpec("selection", "one per (object, selector, objective, grip, budget, trial, grasp) chosen for "
                                   "simulation", ("object", "selector", "objective", "grip", "budget", "trial", "rank"), (
    OBJECT,
    Column("selector", "string", doc='which rule chose the grasp: "all", "stratified", "plan", or a bandit or '
                                     'planning policy ("thompson", "uniform", "dexnet", "dexnet_no_prior", ...)'),
    Column("objective", "string", doc='for a planning policy: what its bandit maximised (planning.objectives: '
                                      '"fc_paper" force closure, "load", "pads", "pads_clear", ...); "" otherwise'),
    Column("grip", "string", doc='the grip condition the objective was evaluated at (a load objective depends on '
                                 'it); "" when the choice holds for every grip'),
    Column("budget", "int64", doc="for a policy: the iterations after which it returned the grasp (-1: not a "
                                  "budgeted pick)"),
    Column("trial", "int64", doc="for a policy: the bandit run (its random stream); 0 otherwise"),
    GRASP_ID,
    Column("rank", "int64", doc="0 = the selector's first choice"),
))

PLAN = TableSpec("plan", "one per (object, grasp) of a plan run: the planner's beliefs after its budget",
                 ("object", "grasp_id"), (
    OBJECT, GRASP_ID,
    Column("policy", "string", doc='the planner ("dexnet": correlated Thompson sampling with priors from the database)'),
    Column("objective", "string", doc='what it maximised: the per-draw predictor its pulls observe and its priors '
                                      'come from (planning.objectives; "fc_paper": force closure, the paper\'s)'),
    Column("grip", "string", doc='the grip condition the objective was evaluated at ("" when it does not depend '
                                 'on the grip)'),
    Column("label_rate", "float64", doc="the fraction of the grasp's label draws the objective holds on (for "
                                        "fc_paper: P_F)"),
    Column("prior_alpha", "float64", doc="the Beta prior from the nearest prior objects (CCBP at the planner's strength; "
                                         "Beta(1, 1) for an object beyond the novelty gate)"),
    Column("prior_beta", "float64"),
    Column("alpha", "float64", doc="the posterior after the budget"), Column("beta", "float64"),
    Column("mean", "float64", doc="posterior mean: the planner's estimate of P_F"),
    Column("lcb", "float64", doc="the lower confidence bound the returned grasp maximises"),
    Column("rank", "int64", doc="0 = the grasp the planner returns"),
    Column("pulls", "int64", doc="evaluations of the objective on the grasp (label draws 0 .. pulls-1)"),
    Column("successes", "int64", doc="of them where it held"),
))

NEIGHBOURS = TableSpec("neighbours", "one per (object, prior object) whose grasps seeded the object's priors",
                       ("object", "rank"), (
    OBJECT,
    Column("rank", "int64", doc="0 = the nearest"),
    Column("neighbour", "string", doc="the database object"),
    Column("category", "string", doc="its category"),
    Column("distance", "float64", doc="squared distance in the database's shape-feature (psi) space"),
))

ASSETS = TableSpec("assets", "one per (object, decomposition settings): the collision geometry both engines use",
                   ("object", "assets_key"), (
    OBJECT,
    Column("assets_key", "string", doc="cache key: hash of the prepared mesh, mass properties and decomposition settings"),
    Column("method", "string", doc='"coacd", or "convex-hull" when CoACD failed'),
    Column("fell_back", "bool", doc="CoACD failed and the convex hull was used"),
    Column("reason", "string", doc="why it fell back (empty otherwise)"),
    Column("pieces", "int64", doc="convex pieces"),
    Column("vertices", "int64", doc="vertices over all pieces"),
    Column("seconds", "float64", "s", doc="decomposition wall time when it was made"),
    Column("outside_fraction", "float64", doc="the pieces' volume outside the true surface, as a fraction of the "
                                              "object's volume"),
    Column("max_outside_distance", "float64", "m", doc="the pieces' vertices' largest distance outside the surface"),
    Column("max_outside_depth", "float64", "m", doc="the deepest point of the pieces outside the surface"),
    Column("refinements", "int64", doc="finer CoACD reruns made to bring the fit within the bounds"),
    Column("flagged", "bool", doc="the fit is still outside decomposition.max_outside_fraction / _distance: the "
                                  "simulated object is fatter than the true one"),
))

TRIAL_COLUMNS = (
    OBJECT, GRASP_ID, *LABEL_CONDITION, DRAW, *CONDITION,
    Column("outcome", "string", doc='"held", "dropped", "missed", "start_in_collision" or "unstable" (docs/sim.md)'),
    Column("held", "bool", doc='outcome == "held": the simulated success, the strict criterion (within the slip '
                               'and rotation bounds for the whole load phase)'),
    Column("held_loose", "bool", doc="the loose criterion: the same slip bound, rotation up to "
                                     "timing.loose_rotation (45 degrees)"),
    Column("held_in_gripper", "bool", doc="the object never left the gripper during the load (any slip, any "
                                          "rotation)"),
    Column("stage", "string", doc='the furthest stage reached: "none", "reached" (approach done), "closed" (both '
                                  'pads on the object), "held" (under load)'),
    Column("slip", "float64", "m", "palm", doc="object centre's motion in the palm frame, end of closing to end of trial"),
    Column("slip_angle", "float64", "rad", "palm", doc="object's rotation in the palm frame over the same span"),
    Column("slip_max", "float64", "m", "palm", doc="the largest slip over the load phase (the success bound's measure)"),
    Column("rotation_max", "float64", "rad", "palm", doc="the largest rotation over the load phase"),
    Column("grip_force", "float64", "N", doc="the force each finger squeezed with"),
    Column("approach_contact", "bool", doc="the approach touched the object before closing"),
    Column("push_distance", "float64", "m", doc="how far the approach moved the object"),
    Column("push_rotation", "float64", "rad", doc="how far the approach turned the object"),
    Column("start_overlap", "float64", "m", doc="the engine's own gripper-object overlap at the start pose"),
    Column("max_penetration", "float64", "m", doc="the deepest gripper-object penetration the engine reported at "
                                                  "any control period after the start"),
    Column("time_of_loss", "float64", "s", doc="after the load phase began; NaN unless dropped"),
    Column("closed_gap", "float64", "m", doc="pad gap after closing (NaN if closing never finished)"),
    Column("end_phase", "string", doc='where the trial ended or the object was lost ("start", "close", "lift", "hold", ...)'),
    Column("sim_time", "float64", "s", doc="simulated time"),
    *_twist("object_twist", "the draw's object-pose twist"),
    *_twist("gripper_twist", "the draw's gripper-pose twist"),
    Column("friction", "float64", doc="the draw's friction coefficient (the analytic label's)"),
    Column("analytic_contact", "string", doc="jaw closing of the same draw, analytically"),
    Column("closure", "bool", doc="analytic force closure of the same draw"),
    Column("gripper_clear", "bool", doc="the analytic clearance check of the same draw (null: not checked)"),
    *DRAW_PREDICTORS,
    Column("pf", "float64", doc="the grasp's P_F under the same noise condition"),
    Column("pf_clear", "float64", doc="the grasp's P_F with the gripper's body checked, same noise condition"),
    Column("grasp_epsilon", "float64", doc="the grasp's nominal Ferrari-Canny epsilon (bounded torsion)"),
)
# What a simulation worker returns per trial (the rest is joined from the analytic tables).
SIM_COLUMNS = TRIAL_COLUMNS[:TRIAL_COLUMNS.index(next(c for c in TRIAL_COLUMNS if c.name == "friction"))]

TRIALS = TableSpec("trials", "one per simulated trial (object, grasp, label condition, draw, engine, variant, "
                             "protocol), with the analytic label of the same draw",
                   ("object", "grasp_id", *LABEL_KEY, "draw", "engine", "variant", "protocol"), TRIAL_COLUMNS)

SIM_CHUNK = TableSpec("sim", "a simulation task's trials, before the analytic columns are joined",
                      TRIALS.key, SIM_COLUMNS)

GRASP_TRIALS = TableSpec("grasp_trials", "one per (grasp, label condition, simulated condition) that was simulated",
                         ("object", "grasp_id", *LABEL_KEY, "engine", "variant", "protocol"), (
    OBJECT, GRASP_ID, *LABEL_CONDITION, *CONDITION,
    Column("trials", "int64"),
    Column("held", "int64", doc="trials held (strict)"),
    Column("held_loose", "int64", doc="trials held under the loose criterion"),
    Column("held_in_gripper", "int64", doc="trials whose object stayed in the gripper"),
    Column("success_rate", "float64", doc="held / trials"),
    Column("pf", "float64", doc="P_F under the same noise condition (predictions.parquet)"),
    Column("pf_clear", "float64"), Column("epsilon", "float64"),
    Column("analytic_rate", "float64", doc="fraction of the simulated draws in analytic force closure"),
    Column("mean_slip", "float64", "m", "palm"),
    *OUTCOME_COUNTS,
))

FAILURES = TableSpec("failures", "one per task that failed every attempt and has not succeeded since",
                     ("stage", "task"), (
    Column("stage", "string"), Column("task", "string", doc="the task id"),
    Column("object", "string"), Column("engine", "string"), Column("variant", "string"), Column("protocol", "string"),
    Column("attempts", "int64"),
    Column("error", "string", doc="the last attempt's exception, one line"),
))

RUN_TABLES = (OBJECTS, GRASPS, DRAWS, PREDICTIONS, SELECTION, PLAN, NEIGHBOURS, ASSETS, TRIALS, GRASP_TRIALS, FAILURES)

RUN_FOLDER = (
    ("manifest.json", "kind, layout version, the pinned config of every stage that ran (label, selection, "
                      "simulation), seed, package versions, git revision, and which command extended it; "
                      "`sources`: every object any command put in the folder, with its settings; `inputs`: the "
                      "gripper profile's digest (experiments.pipeline.inputs checks both on every rerun)"),
    ("objects/<name>/prepared/", "the prepared object: vertices.npy, faces.npy (principal-frame mesh, m), sdf.npy "
                                 "(float32 grid, m, negative inside), object.json (transform, mass properties, SDF "
                                 "origin and spacing, notes); read it with planning.mesh.load_prepared"),
    ("chunks/<stage>/<task>.parquet", "one file per finished task, written atomically: a rerun runs only the "
                                      "missing ones; the tables below are rebuilt from them"),
    ("<table>.parquet", "the tables below"),
    ("timing.json", "per command: each stage's tasks, wall time and summed task time (varies; not a result)"),
    ("report/", "dexsim report: index.html, PNG plots, the numbers as CSV, videos/"),
    (".lock", "held while a command writes the folder; a second writer refuses"),
    (".status/<stage>/<task>.json", "while a task runs: what it is doing, for the progress line "
                                    "(experiments.run.progress; removed when it ends)"),
)


UNITS_AND_SIZE = """Units and size (planning.units). Objects keep their true size. The file's
coordinates are multiplied by `scale` (a manifest's or `--scale`), then the
unit is judged on the longest side of the principal-frame box: metres are
kept whenever they give 10 mm to 2 m (`prepare.min_extent`,
`prepare.max_extent`); otherwise cm, mm or inch is applied only when it is
the one unit giving a hand-held 10 mm to 0.5 m object
(`prepare.guess_max_extent`), and said in `notes`. Several such units (a
10.3-unit butter pack is 103 mm in cm, 10.3 mm in mm, 262 mm in inches) or
none: the object is refused naming them; say which with `--units`
(`prepare.units` = auto, m, cm, mm, inch; a manifest entry's `units`).
URDF, MJCF and glTF are metres by specification. A longest side under 10 mm
(twice the default 5 mm pose noise) is refused as too small to grasp, one
beyond 2 m as not an object. An object whose narrowest width exceeds the
gripper's opening keeps its size with a note naming both; only narrower
features (edges, rims, handles) can be grasped, and the sampler reports it
when none fits. Rescaling to fit the gripper (the paper's database practice:
the smallest side shrunk to `fit_fraction` of the opening) happens only with
`prepare.rescale = true`, which the database build sets, and is noted.
Robot files: `prepare.geometry` chooses visual (default) or collision
geometry; a URDF's links are placed by their joints at zero in the root
link's frame, an MJCF model's geoms in their body's frame; an MJCF's
textures are not read (only its geometry is needed).

Mass (`mass`, `density`, `mass_from`). Every object is a uniform solid of its
shape (centre of mass and inertia from the mesh). Its mass is, first, the one
the user gave (a manifest entry's `mass` or `density`, `--mass`, `--density`),
else the file's (a URDF's or MJCF's `<inertial>` mass, an MJCF geom's `mass`
or `density`), else `prepare.density` x volume: 1000 kg/m^3 unless set, about
a solid plastic part, which the terminal says after every label.

### grasps.parquet

`object`, `grasp_id` (0..K-1, the id that keys the noise draws),
`center_{x,y,z}`, `axis_{x,y,z}` (unit; jaw 1 starts at centre - width/2 axis),
`approach_{x,y,z}` (unit, orthogonal to the axis; fingers point along it),
`width` (m), `nominal_contact` ("ok", "missed", "start_inside"),
`contact{1,2}_{x,y,z}`, `normal{1,2}_{x,y,z}` (unit, inward) at the nominal
pose, `pf`, `pf_ci_low`, `pf_ci_high` (Wilson score interval at the config's
`confidence`), `n_draws`, `n_missed` (draws where the jaws closed on nothing),
`n_start_inside` (draws where a jaw started inside the object), `epsilon`
(Ferrari-Canny L1 at the nominal contacts and the mean friction, torques
divided by the object's largest com-to-surface distance), `pf_clear` (the
fraction of draws in force closure with the open gripper's pads and palm
clear of the object; NaN when `gripper_collisions` is off), `n_collision`
(draws where the open gripper started more than 1 mm inside the object; -1
when not checked).

### draws.parquet

`object`, `grasp_id`, `draw` (index i; the draw is a pure function of
(seed, object, grasp_id, i), see planning.noise), `friction` (the draw's
coefficient), `contact` ("ok", "missed", "start_inside"), `closure` (bool,
analytic force closure under this draw), `gripper_clear` (bool or null: the
open gripper starts clear of the object under this draw)."""

GRASP_FILES = """## Grasps files (`planning.grasp_io`)

Grasps from other planners, and dexsim's own exported, as gripper poses in
the mesh file's frame: its axes and origin, in metres at the true size
(file units times the object's `scale`; for URDF/MJCF the root link's or
body's frame). Gripper frame `center` (dexsim): origin at the grasp centre,
x the closing axis, z the approach (fingers along +z). Gripper frame
`franka_hand` (ACRONYM, Contact-GraspNet, GraspGen): same axes, origin at
the Franka hand's base, 0.1034 m behind the centre along z.

| layout | contents |
| --- | --- |
| CSV | `x, y, z` (m) and `qw, qx, qy, qz` (scalar first) or `r00` ... `r22`; optional `width` (m); other columns are per-grasp values; leading `# key: value` lines: `frame`, `closing`, `approach`, `depth`, `object_file`, `object_scale` |
| NPZ | `poses` (N, 4, 4) or `position` (N, 3) + `quaternion` (N, 4); optional `width`; the same keys as 0-d arrays; other (N,) arrays are per-grasp values |
| JSON | `{"format": "dexsim-grasps", "version": 1, "frame", "closing", "approach", "depth", "object_file", "object_scale", "poses", "width", "columns": {name: [...]}}`; ACRONYM's JSON (`transforms`, `quality_flex_object_in_gripper`) is read too |
| HDF5 (ACRONYM) | `grasps/transforms` (N, 4, 4) in the franka_hand frame, `grasps/qualities/<group>/<name>` (N,) (dexsim's under `dexsim/`), `object/file`, `object/scale`, `gripper/type`, `gripper/configuration` (half the opening); dexsim adds `grasps/width` and the frame as attributes of `grasps/transforms` |

Real robot trials. A file may also give each row's object pose when the
grasp was tried (CSV `object_x, object_y, object_z` with `object_qw ...
object_qz` or `object_r00 ... object_r22`; NPZ and JSON `object_poses`
(N, 4, 4); HDF5 `grasps/object_poses`): the grasp poses are then in that
world frame, the grasp is taken relative to the object, and the object's
orientation (how it stood to gravity) is kept for the load predictors and
both simulators (`world_q*` in grasps.parquet). Real outcomes are per-grasp
columns: `success` (each row one trial: 0/1, true/false, success/failure)
or `success_rate` with an optional `trials` count; the object's mass a key
(CSV `# object_mass: 0.003`, NPZ/JSON `object_mass`, HDF5 `object/mass` as
ACRONYM writes it; kg), which replaces the mesh's density-based mass.
`dexsim simulate MESH --grasps FILE` then scores each engine and each
predictor against the real outcomes (accuracy, the confusion counts,
ROC-AUC, intervals over the real grasps), on the terminal and first in the
report (`report/real_agreement.csv`, `report/real_grasps.csv`); `--set
label.KEY=VALUE` sets the label as in any run (the noise measured on the
robot, the grip force it used: `--set 'label.grips=[{mode = "absolute",
force = 20}]'`).

Importing refuses, in one line naming the file and rows: malformed poses
(shape, NaN, rotations that are not orthonormal right-handed), quaternions
not of unit length, an `object_scale` other than the prepared object's,
widths other than the gripper's opening by more than 1 mm (unless evaluated
from the full opening, as dexsim's jaws always start; `dexsim simulate --grasps`
names the bundled gripper profiles whose opening fits), files whose grasp
centres are mostly more than one opening from the object, and grasps whose
jaws mostly close on nothing or start inside the object at their nominal pose
(a frame or unit mistake: the message says how far the grasps' mean centre
lies from the object's, and which `--grasp-frame` would make them touch).
Measured poses are a little off: rotations within 0.05 of orthonormal
(max |R^T R - I|) and quaternions within 0.05 of unit length are replaced
by the nearest rotation, with a warning naming the rows and the largest
correction; beyond that they are refused."""

NOTES = {"objects": UNITS_AND_SIZE}


def markdown() -> str:
    """docs/formats.md: the run folder and every table."""
    lines = ["# Output formats", "",
             "<!-- Generated by `python -m experiments.run.schema > docs/formats.md`; edit experiments/run/schema.py. -->", "",
             "Every command that writes results (`dexsim label`, `simulate`, `plan`, `sweep`) writes a **run "
             "folder**; later commands extend it (`dexsim simulate RUN` adds the simulation to a labelled run) and "
             "`dexsim report RUN` reads any of them. Tables are Parquet (zstd), written atomically. Units are SI; "
             "the frame \"principal\" is the object's principal frame (origin at the bounding-box centre, z the "
             "first principal axis), \"palm\" the gripper frame (x the closing axis, z the approach).", "",
             "## Run folder", "", "| path | content |", "| --- | --- |"]
    lines += [f"| `{path}` | {doc} |" for path, doc in RUN_FOLDER]
    for spec in RUN_TABLES:
        lines += ["", f"## {spec.name}.parquet", "", f"Rows: {spec.row}. Key: "
                  + ", ".join(f"`{k}`" for k in spec.key) + ".", "",
                  "| column | type | unit | frame | meaning |", "| --- | --- | --- | --- | --- |"]
        lines += [f"| `{c.name}` | {c.type} | {c.unit} | {c.frame} | {c.doc} |" for c in spec.columns]
        if spec.name in NOTES:
            lines += ["", NOTES[spec.name]]
    lines += ["", GRASP_FILES]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(markdown())
