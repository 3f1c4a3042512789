"""What a run folder was made from, read back from its manifest: the label config and sources,
the planner, the simulation (experiments.run.store pins each stage's section)."""

from __future__ import annotations

from pathlib import Path

from experiments.pipeline.label import LabelConfig
from experiments.pipeline.plan import PlannerConfig
from experiments.pipeline.simulate import SimulationConfig
from experiments.run.config import ConfigError, build, to_dict
from experiments.run.objects import ObjectSource
from experiments.run.store import RunFolderError, read_manifest

RUN_KIND = "run"


def _source_record(s: ObjectSource) -> dict:
    record = {"name": s.name, "path": str(s.path) if s.path is not None else "", "scale": s.scale,
              "category": s.category, "units": s.units, "geometry": s.geometry, "grasps": s.grasps}
    # Only a corpus object records its index and seed: a file's record reads as it always did.
    return record | ({"corpus_index": s.corpus_index, "corpus_seed": s.corpus_seed} if s.generated else {})


def label_section(config: LabelConfig, sources: list[ObjectSource]) -> dict:
    """The label section a run pins: the config and every source."""
    return {"config": to_dict(config), "sources": [_source_record(s) for s in sources]}


def label_of_run(folder: str | Path) -> tuple[LabelConfig, list[ObjectSource]]:
    """The label config and the sources a run folder was labelled with. Raises RunFolderError."""
    manifest = read_manifest(folder, RUN_KIND)
    section = manifest["pinned"].get("label")
    if section is None:
        raise RunFolderError(f"{folder}: holds no labels (run `dexsim label` first)")
    try:
        config = build(LabelConfig, section["config"])
    except ConfigError as exc:
        raise RunFolderError(f"{folder}/manifest.json: {exc}") from None
    return config, [ObjectSource(**(s | {"path": Path(s["path"]) if s["path"] else None})) for s in section["sources"]]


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
