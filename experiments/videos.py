"""Replay videos of a run's trials: the same trial as in the tables, with the camera on.

Everything a replay needs (the label config, the objects, the grasps, the simulation
conditions) comes from the run folder, so any folder `dexsim simulate` or `dexsim sweep`
wrote can be filmed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from experiments import schema
from experiments.label import grasps_from_table, labelled_objects
from experiments.simulate import DEFAULT_CACHE_DIR, DEFAULT_VARIANT, variant_configs
from experiments.store import RunFolderError
from experiments.sweep import label_of_run, simulation_of_run
from planning.mesh import load_prepared
from planning.noise import draws_for_grasps, nominal_draws
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.gripper import check_width, load_gripper
from sim.session import open_session
from sim.video import VideoConfig, record_trial

log = logging.getLogger(__name__)

VIDEO = VideoConfig(width=480, height=352)


@dataclass(frozen=True)
class Replay:
    """A rendered trial: the mp4, what happened on camera (outcome name, slip in m, the phase it
    ended in) and the frames written (-1: an existing video, its outcome from the run's table)."""

    path: Path
    outcome: str
    slip: float
    phase: str
    frames: int


def video_name(row) -> str:
    return f"{row.object}_g{row.grasp_id}_d{row.draw}_{row.engine}_{row.variant}_{row.protocol}.mp4"


def _condition(run: Path, engine: str, variant: str, protocol: str) -> SimConfig:
    simulation = simulation_of_run(run)
    if simulation is None:
        raise RunFolderError(f"{run}: has not been simulated; give the simulation settings explicitly")
    conditions = variant_configs(simulation)
    try:
        return conditions[(engine, variant, protocol)]
    except KeyError:
        raise RunFolderError(f"{run}: simulated no condition {engine}/{variant}/{protocol} "
                             f"(have: {', '.join('/'.join(k) for k in conditions)})") from None


def replay(run: str | Path, name: str, grasp_id: int, draw: int | None, engine: str, out: str | Path,
           settings: SimConfig | None = None, cache_dir: str | Path = DEFAULT_CACHE_DIR,
           video: VideoConfig = VideoConfig()) -> Replay:
    """Render one trial of a run to an mp4: grasp ``grasp_id`` of object ``name`` under label draw
    ``draw`` (None: the nominal pose and the mean friction). settings: the simulator's settings
    (default: the run's default condition for ``engine``). Raises RunFolderError for an object,
    grasp or condition the run does not have, GripperError for a gripper of another width."""
    run = Path(run)
    label, _ = label_of_run(run)
    if name not in labelled_objects(run):
        raise RunFolderError(f"{run}: no labelled object {name!r} (have: {', '.join(labelled_objects(run))})")
    grasps = schema.read(run, schema.GRASPS)
    rows = grasps[grasps.object == name].sort_values("grasp_id")
    match = rows[rows.grasp_id == grasp_id]
    if match.empty:
        raise RunFolderError(f"{run}: object {name!r} has no grasp {grasp_id} (0..{len(rows) - 1})")
    if draw is not None and not 0 <= draw < label.n_draws:
        raise RunFolderError(f"{run}: draw {draw} is not a label draw (0..{label.n_draws - 1})")
    if settings is None:
        simulation = simulation_of_run(run)
        protocol = simulation.protocols[0] if simulation else "lift"
        settings = _condition(run, engine, DEFAULT_VARIANT, protocol) if simulation else SimConfig(gripper=label.gripper)
    check_width(load_gripper(settings.gripper), label.prepare.gripper_width, f"the labels in {run}")
    grasp = grasps_from_table(match)[0]
    d = (nominal_draws(label.noise, (1, 1)) if draw is None
         else draws_for_grasps(label.noise, label.seed, name, [grasp_id], [draw]))
    obj = load_prepared(run / "objects" / name / "prepared")
    assets = collision_assets(obj, cache_dir, settings.decomposition)
    with open_session(engine, obj, assets, settings, visual=True, friction_mean=label.noise.friction_mean) as session:
        outcome, frames = record_trial(session, grasp, d.object_pose[0, 0], d.gripper_offset[0, 0],
                                       d.friction[0, 0], out, video)
    return Replay(Path(out), outcome.outcome, outcome.slip, outcome.phase, frames)


def render_trials(run: str | Path, picks: pd.DataFrame, out: str | Path, cache_dir: str | Path = DEFAULT_CACHE_DIR,
                  video: VideoConfig = VIDEO) -> list[Replay]:
    """Render each picked row (object, grasp_id, draw, engine, variant, protocol) of the run's trials
    table into folder ``out``, in row order. Existing videos are kept (names are deterministic), so
    a rerun renders only what is missing; their outcome is then the table's."""
    run, out = Path(run), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rendered = []
    for row in picks.itertuples(index=False):
        path = out / video_name(row)
        if path.exists():
            rendered.append(Replay(path, row.outcome, row.slip, row.end_phase, -1))
            continue
        settings = _condition(run, row.engine, row.variant, row.protocol)
        rendered.append(replay(run, row.object, int(row.grasp_id), int(row.draw), row.engine, path, settings,
                               cache_dir, video))
    return rendered


def surprising_videos(run: str | Path, count: int, cache_dir: str | Path = DEFAULT_CACHE_DIR) -> list[tuple[str, Path]]:
    """Render the report's most surprising trials (high P_F dropped, low P_F held); (caption, path) pairs."""
    from experiments.report import surprising_draws
    run = Path(run)
    if count <= 0 or not (run / "trials.parquet").exists():
        return []
    picks = surprising_draws(schema.read(run, schema.TRIALS), count)
    rendered = render_trials(run, picks, run / "report" / "videos", cache_dir)
    return [(f"{r.object} grasp {r.grasp_id} draw {r.draw}, {r.engine}/{r.variant}/{r.protocol}: "
             f"P_F {r.pf:.2f}, {r.outcome} in the run, {v.outcome} on camera", v.path)
            for r, v in zip(picks.itertuples(index=False), rendered)]


def best_and_worst_videos(run: str | Path, objects: tuple[str, ...] = ("mug", "bunny"),
                          cache_dir: str | Path = DEFAULT_CACHE_DIR) -> list[tuple[str, Path]]:
    """Videos of the highest- and lowest-P_F executed grasp of a few objects in every engine (draw 0)."""
    run = Path(run)
    d = schema.read(run, schema.TRIALS)
    protocol = simulation_of_run(run).protocols[0]
    d = d[(d.draw == 0) & (d.variant == DEFAULT_VARIANT) & (d.protocol == protocol)]
    names = [n for n in objects if n in set(d.object)] or sorted(set(d.object))[:2]
    picks, captions = [], []
    for name in names:
        rows = d[d.object == name]
        for which, pf in (("best", rows.pf.max()), ("worst", rows.pf.min())):
            grasp_id = int(rows[rows.pf == pf].grasp_id.min())
            for _, row in rows[rows.grasp_id == grasp_id].sort_values("engine").iterrows():
                picks.append(row)
                captions.append(f"{name}: {which} executed grasp {grasp_id} (P_F {pf:.2f}), {row.engine}, "
                                f"draw 0: {row.outcome}")
    if not picks:
        return []
    rendered = render_trials(run, pd.DataFrame(picks), run / "report" / "videos", cache_dir)
    return [(caption, v.path) for caption, v in zip(captions, rendered)]
