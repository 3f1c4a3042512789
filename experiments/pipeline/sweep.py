"""`dexsim sweep`: a TOML config (objects, label, selection, plan, simulation, executor, report)
run through the whole chain (experiments.pipeline.chain) into one run folder."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from experiments.pipeline.chain import RunResult, execute
from experiments.pipeline.label import LabelConfig
from experiments.pipeline.plan import PlannerConfig
from experiments.pipeline.selection import SelectionConfig
from experiments.pipeline.simulate import SimulationConfig, variant_configs
from experiments.run.config import ConfigError, apply_overrides, build, load_toml
from experiments.run.executors import ExecutorConfig
from experiments.run.objects import ObjectSource, load_manifest, sources_from_paths
from experiments.run.stages import SILENT, Reporter

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
DEMO_CONFIG = CONFIG_DIR / "demo.toml"


@dataclass(frozen=True)
class ObjectsConfig:
    """Which objects: a manifest and/or mesh paths (files or folders), optionally
    filtered by name and truncated to the first ``limit`` (0 = all)."""

    manifest: str = ""
    paths: tuple[str, ...] = ()
    scale: float = 1.0
    names: tuple[str, ...] = ()
    limit: int = 0


@dataclass(frozen=True)
class ReportConfig:
    """videos: replay videos of the most surprising draws (high P_F dropped, low P_F held);
    object_videos: a per-object replay (best and worst grasp by P_F, PyBullet and MuJoCo side by
    side, experiments.report.videos.object_replays) of every simulated object."""

    videos: int = 6
    bootstrap: int = 1000
    object_videos: bool = False


@dataclass(frozen=True)
class SweepConfig:
    """label, objects, selection, simulation, executor, report: the stages' settings (docs/runs.md).
    plan: the database and planner, used when the selection executes the planner's grasps
    (selection.mode = "plan") or the grasps planning policies return (selection.policies)."""

    label: LabelConfig = field(default_factory=LabelConfig)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    plan: PlannerConfig = field(default_factory=PlannerConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    report: ReportConfig = field(default_factory=ReportConfig)

    def __post_init__(self) -> None:
        if self.simulation.draws > self.label.n_draws:
            raise ValueError(f"simulation.draws ({self.simulation.draws}) cannot exceed label.n_draws "
                             f"({self.label.n_draws}): simulated draws are a subset of the labelled ones")


def load_sweep_config(path: str | Path | None, overrides: list[str]) -> tuple[SweepConfig, Path]:
    """A sweep config from TOML plus overrides; relative object paths resolve against the file.

    The gripper the grasps are planned for is the simulated one (simulation.settings.gripper):
    the label config is planned for it (LabelConfig.for_gripper); naming another gripper
    in the label table, or setting the jaw opening or boxes by hand, is an error.
    """
    path = Path(path) if path else None
    mapping = apply_overrides(load_toml(path) if path else {}, overrides)
    base = path.parent if path else Path.cwd()
    planned = mapping.get("label", {})
    if planned.get("prepare", {}).get("gripper_width") is not None or planned.get("sampler", {}).get("jaws"):
        raise ConfigError("label.prepare.gripper_width and label.sampler.jaws come from the gripper profile "
                          "in a sweep; set simulation.settings.gripper instead")
    config = build(SweepConfig, mapping)
    settings = config.simulation.settings
    if "gripper" in planned and planned["gripper"] != settings.gripper:
        raise ConfigError(f"label.gripper ({planned['gripper']!r}) differs from simulation.settings.gripper "
                          f"({settings.gripper!r}); a sweep plans for what it simulates: set only the latter")
    config = dataclasses.replace(config, label=config.label.for_simulation(settings))
    variant_configs(config.simulation)       # every simulation variant must build, before any work starts
    return config, base


def resolve_sources(config: ObjectsConfig, base: Path) -> list[ObjectSource]:
    sources: list[ObjectSource] = []
    if config.manifest:
        manifest = Path(config.manifest)
        sources += load_manifest(manifest if manifest.is_absolute() else base / manifest)
    sources += sources_from_paths([p if Path(p).is_absolute() else base / p for p in config.paths], config.scale)
    if config.names:
        keep = set(config.names)
        sources = [s for s in sources if s.name in keep]
    return sources[: config.limit] if config.limit else sources


def run_sweep(config: SweepConfig, sources: list[ObjectSource], out: str | Path,
              reporter: Reporter = SILENT, redo_changed: bool = False) -> RunResult:
    """Every stage of a sweep into ``out`` (resuming it if it holds the same sweep; redo_changed: see
    experiments.pipeline.chain.execute)."""
    if not sources:
        raise ConfigError("the config selects no objects (objects.manifest / objects.paths / objects.names)")
    uses_plan = config.selection.mode == "plan" or bool(config.selection.policies)
    return execute(out, config.label, sources, config.selection, config.simulation, config.executor, reporter,
                   planner=config.plan if uses_plan else None, redo_changed=redo_changed)
