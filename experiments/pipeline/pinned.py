"""What a run folder was made from, read back from its manifest: the label config and sources,
the planner, the simulation (experiments.run.store pins each stage's section)."""

from __future__ import annotations

from pathlib import Path

from experiments.pipeline.inputs import migrate_run_manifest, run_sources
from experiments.pipeline.label import LabelConfig
from experiments.pipeline.plan import PlannerConfig
from experiments.pipeline.simulate import SimulationConfig
from experiments.run.config import ConfigError, build, to_dict
from experiments.run.objects import ObjectSource
from experiments.run.store import RunFolderError, read_manifest

RUN_KIND = "run"


def label_section(config: LabelConfig) -> dict:
    """The label section a run pins: the config (its objects are a record of their own,
    experiments.pipeline.inputs)."""
    return {"config": to_dict(config)}


def label_of_run(folder: str | Path) -> tuple[LabelConfig, list[ObjectSource]]:
    """The label config and the sources a run folder was labelled with. Raises RunFolderError."""
    manifest = migrate_run_manifest(read_manifest(folder, RUN_KIND))
    section = manifest["pinned"].get("label")
    if section is None:
        raise RunFolderError(f"{folder}: holds no labels (run `dexsim label` first)")
    try:
        config = build(LabelConfig, section["config"])
    except ConfigError as exc:
        raise RunFolderError(f"{folder}/manifest.json: {exc}") from None
    return config, run_sources(manifest)


def planner_of_run(folder: str | Path) -> PlannerConfig | None:
    """The planner settings a run pins (None for a run without a plan)."""
    section = read_manifest(folder, RUN_KIND)["pinned"].get("plan")
    if section is None:
        return None
    return build(PlannerConfig, {k: v for k, v in section.items() if k not in ("weights", "strength")})


def simulation_of_run(folder: str | Path) -> SimulationConfig | None:
    """The simulation config a run folder pins (None if it has not been simulated)."""
    section = read_manifest(folder, RUN_KIND)["pinned"].get("simulation")
    if section is None:
        return None
    return build(SimulationConfig, {k: v for k, v in section.items() if k != "conditions"})
