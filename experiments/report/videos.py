"""Replay videos of a run's trials: the same trial as in the tables, with the camera on.

Everything a replay needs (the label config, the objects, the grasps, the simulation
conditions) comes from the run folder, so any folder `dexsim simulate` or `dexsim sweep`
wrote can be filmed. Every frame says what it shows (sim.video): the object, grasp and
draw, the engine, the grasp's P_F and other predictors of the labels, the phase, the
time and the outcome.

* :func:`replay`: one trial, one engine, one mp4.
* :func:`object_replay` / :func:`object_replays`: per object, its best and its worst grasp
  by P_F on the same draw, PyBullet and MuJoCo side by side (1280 x 480), each grasp after
  a title card; one mp4 per object.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.pipeline.label import LabelConfig, grasps_from_table, labelled_objects, world_from_table
from experiments.pipeline.pinned import label_of_run, simulation_of_run
from experiments.pipeline.simulate import DEFAULT_CACHE_DIR, DEFAULT_VARIANT, variant_configs
from experiments.report.analysis import SURPRISING, surprising_draws
from experiments.run import schema
from experiments.run.store import RunFolderError
from planning.mesh import load_prepared
from planning.noise import draws_for_grasps, nominal_draws
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.gripper import check_width
from sim.gripper_profiles import load_gripper
from sim.session import open_session
from sim.video import Film, VideoConfig, film_trial, side_by_side, title_card, write_mp4

log = logging.getLogger(__name__)

VIDEO = VideoConfig()
# The engines of a per-object replay, left to right.
SIDE_BY_SIDE = ("pybullet", "mujoco")
TITLE_SECONDS = 1.5
# The objects a demo's report films per object (their best and worst grasp), when the run has them.
DEMO_OBJECTS = ("mug", "bunny")
# Grasp predictors shown on the frames when the labels have them (grasps / predictions tables).
_SHOWN = (("pf", "P_F"), ("pf_clear", "P_F clear"), ("p_clear", "clear"), ("pf_load", "P_F load"),
          ("pf_pads", "P_F pads"), ("epsilon", "eps"))


@dataclass(frozen=True)
class Replay:
    """A rendered trial: the mp4, what happened on camera (outcome name, slip in m, the phase it
    ended in) and the frames written (-1: an existing video, its outcome from the run's table)."""

    path: Path
    outcome: str
    slip: float
    phase: str
    frames: int


@dataclass(frozen=True)
class ObjectReplay:
    """A per-object replay: the mp4; which grasps (best, worst by P_F) on which draw; each grasp's P_F, its
    outcome on camera and its clip's length in frames per engine ({grasp_id: {engine: ...}}); the frames
    written (each grasp: a title card, then the longer engine's clip); a caption for reports."""

    path: Path
    object: str
    grasps: tuple[int, ...]
    draw: int | None
    pf: dict[int, float]
    outcomes: dict[int, dict[str, str]]
    clip_frames: dict[int, dict[str, int]]
    frames: int
    caption: str


def video_name(row) -> str:
    return (f"{row.object}_g{row.grasp_id}_d{row.draw}_{row.noise}_{row.grip}_{row.support}_{row.engine}_"
            f"{row.variant}_{row.protocol}.mp4")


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


def _default_settings(run: Path, engine: str, label: LabelConfig) -> SimConfig:
    """The run's default condition for ``engine`` (its first protocol), or the label's gripper unsimulated."""
    simulation = simulation_of_run(run)
    if simulation is None:
        return SimConfig(gripper=label.gripper)
    return _condition(run, engine, DEFAULT_VARIANT, simulation.protocols[0])


def _grasp_rows(run: Path, name: str) -> pd.DataFrame:
    if name not in labelled_objects(run):
        raise RunFolderError(f"{run}: no labelled object {name!r} (have: {', '.join(labelled_objects(run))})")
    grasps = schema.read(run, schema.GRASPS)
    return grasps[grasps.object == name].sort_values("grasp_id")


def _in_condition(table: pd.DataFrame, condition: tuple[str, str, str]) -> pd.Series:
    return np.logical_and.reduce([table[k] == v for k, v in zip(schema.LABEL_KEY, condition)])


def _header(run: Path, row: pd.Series, draw: int | None, friction: float, condition: tuple[str, str, str]) -> list[str]:
    """The frames' top lines: what is filmed; the grasp's predictors; this draw's friction and analytic label."""
    values = dict(row)
    predictions = schema.read(run, schema.PREDICTIONS, required=False)
    match = predictions[(predictions.object == row.object) & (predictions.grasp_id == row.grasp_id)
                        & _in_condition(predictions, condition)]
    if len(match):
        values |= {k: v for k, v in match.iloc[0].items() if k not in values or pd.isna(values[k])}
    what = f"{row.object}  |  grasp {int(row.grasp_id)}  |  " + (
        f"draw {draw}" if draw is not None else "nominal pose, mean friction")
    predictors = "  |  ".join(f"{label} {float(values[key]):.2f}" for key, label in _SHOWN
                              if key in values and values[key] is not None and not pd.isna(values[key]))
    this = f"this draw: mu {friction:.2f}"
    if draw is not None:
        draws = schema.read(run, schema.DRAWS, required=False)
        d = draws[(draws.object == row.object) & (draws.grasp_id == row.grasp_id) & (draws.draw == draw)
                  & _in_condition(draws, condition)]
        if len(d):
            closure = d.iloc[0].closure
            clear = d.iloc[0].gripper_clear
            this += f", force closure {'yes' if closure else 'no'}" + (
                "" if clear is None or pd.isna(clear) else f", gripper clear {'yes' if clear else 'no'}")
    return [what, predictors, this] if predictors else [what, this]


def _film(run: Path, name: str, grasp_id: int, draw: int | None, engine: str, settings: SimConfig | None,
          cache_dir: str | Path, video: VideoConfig, condition: tuple[str, str, str] | None = None) -> Film:
    """Film one trial of the run (see replay)."""
    label, _ = label_of_run(run)
    condition = condition or label.main_condition
    if condition not in label.conditions:
        raise RunFolderError(f"{run}: labelled under {label.conditions}, not under {condition}")
    noise, grip, support = condition
    rows = _grasp_rows(run, name)
    match = rows[rows.grasp_id == grasp_id]
    if match.empty:
        raise RunFolderError(f"{run}: object {name!r} has no grasp {grasp_id} (0..{len(rows) - 1})")
    if draw is not None and not 0 <= draw < label.n_draws:
        raise RunFolderError(f"{run}: draw {draw} is not a label draw (0..{label.n_draws - 1})")
    settings = settings or _default_settings(run, engine, label)
    check_width(load_gripper(settings.gripper), label.prepare.gripper_width, f"the labels in {run}")
    grasp = grasps_from_table(match)[0]
    model = label.noise_model(noise)
    d = (nominal_draws(model, (1, 1)) if draw is None
         else draws_for_grasps(model, label.seed, name, [grasp_id], [draw]))
    obj = load_prepared(run / "objects" / name / "prepared")
    assets = collision_assets(obj, cache_dir, settings.decomposition)
    friction = float(d.friction[0, 0])
    header = _header(run, match.iloc[0], draw, friction, condition)
    world = world_from_table(match)
    with open_session(engine, obj, assets, settings, visual=True, grip=label.grip(grip),
                      friction_mean=label.noise.friction_mean) as session:
        return film_trial(session, grasp, d.object_pose[0, 0], d.gripper_offset[0, 0], friction, video, header,
                          None if world is None else world[0], support)


def replay(run: str | Path, name: str, grasp_id: int, draw: int | None, engine: str, out: str | Path,
           settings: SimConfig | None = None, cache_dir: str | Path = DEFAULT_CACHE_DIR,
           video: VideoConfig = VIDEO, condition: tuple[str, str, str] | None = None) -> Replay:
    """Render one trial of a run to an mp4: grasp ``grasp_id`` of object ``name`` under label draw
    ``draw`` (None: the nominal pose and the mean friction) of a label condition (noise, grip, support;
    None: the run's main one). settings: the
    simulator's settings (default: the run's default condition for ``engine``). Raises RunFolderError for
    an object, grasp or condition the run does not have, GripperError for a gripper of another width."""
    run = Path(run)
    film = _film(run, name, grasp_id, draw, engine, settings, cache_dir, video, condition)
    write_mp4(film.frames, out, video.fps)
    return Replay(Path(out), film.outcome.outcome, film.outcome.slip, film.outcome.phase, len(film.frames))


def render_trials(run: str | Path, picks: pd.DataFrame, out: str | Path, cache_dir: str | Path = DEFAULT_CACHE_DIR,
                  video: VideoConfig = VIDEO) -> list[Replay]:
    """Render each picked row (object, grasp_id, draw, engine, variant, protocol and label condition) of the run's
    trials table into folder ``out``, in row order. Existing videos are kept (names are deterministic), so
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
                               cache_dir, video, tuple(getattr(row, k) for k in schema.LABEL_KEY)))
    return rendered


def surprising_videos(run: str | Path, count: int, cache_dir: str | Path = DEFAULT_CACHE_DIR) -> list[tuple[str, Path]]:
    """Render the report's ``count`` most surprising trials (high P_F dropped, low P_F held), and find the
    videos of the others it lists that an earlier command filmed (``dexsim simulate --videos``); (caption,
    path) pairs."""
    run = Path(run)
    if not (run / "trials.parquet").exists():
        return []
    out = run / "report" / "videos"
    picks = surprising_draws(schema.read(run, schema.TRIALS), max(count, SURPRISING))
    picks = picks[[i < count or (out / video_name(r)).exists() for i, r in enumerate(picks.itertuples(index=False))]]
    rendered = render_trials(run, picks, out, cache_dir)
    return [(f"{r.object} grasp {r.grasp_id} draw {r.draw}, {r.engine}/{r.variant}/{r.protocol}: "
             f"P_F {r.pf:.2f}, {r.outcome} in the run" + (f", {v.outcome} on camera" if v.frames >= 0 else ""), v.path)
            for r, v in zip(picks.itertuples(index=False), rendered)]


def filmed_object_replays(run: str | Path) -> list[tuple[str, Path]]:
    """The per-object replays an earlier command made (:func:`object_replays`), as (caption, path) pairs."""
    out = Path(run) / "report" / "videos"
    return [(json.loads(meta.read_text())["caption"], meta.with_suffix(".mp4"))
            for meta in sorted(out.glob("*_best_worst.json")) if meta.with_suffix(".mp4").exists()]


# -- per-object replays: best and worst grasp by P_F, both engines side by side -------------------------

def title_frames(video: VideoConfig = VIDEO) -> int:
    """Frames of the title card before each grasp of a per-object replay."""
    return int(math.ceil(TITLE_SECONDS * video.fps))


def best_and_worst(run: str | Path, name: str) -> list[tuple[str, int, float]]:
    """The object's best and worst grasp by P_F as (which, grasp_id, P_F): among the grasps the run
    simulated if it simulated any, else among all its labelled grasps; ties go to the lower grasp id.
    One entry when both are the same grasp. Raises RunFolderError for an object the run did not label."""
    run = Path(run)
    rows = _grasp_rows(run, name)
    if rows.empty:
        raise RunFolderError(f"{run}: object {name!r} has no grasps")
    trials = schema.read(run, schema.TRIALS, required=False)
    simulated = set(trials.loc[trials.object == name, "grasp_id"])
    if simulated:
        rows = rows[rows.grasp_id.isin(simulated)]
    ranked = rows.assign(pf=rows.pf.fillna(-1.0)).sort_values(["pf", "grasp_id"], ascending=[False, True])
    best, worst = ranked.iloc[0], ranked.sort_values(["pf", "grasp_id"], ascending=[True, True]).iloc[0]
    picks = [("best", int(best.grasp_id), float(best.pf))]
    if int(worst.grasp_id) != picks[0][1]:
        picks.append(("worst", int(worst.grasp_id), float(worst.pf)))
    return picks


def object_replay(run: str | Path, name: str, out: str | Path, cache_dir: str | Path = DEFAULT_CACHE_DIR,
                  draw: int | None = 0, settings: dict[str, SimConfig] | None = None,
                  video: VideoConfig = VIDEO) -> ObjectReplay:
    """One mp4 for object ``name``: its best and its worst grasp by P_F (:func:`best_and_worst`), each after a
    title card, PyBullet (left) and MuJoCo (right) side by side on the same draw (label draw ``draw`` of the
    full noise model; None: the nominal pose and the mean friction), one (H, 2W) frame per time step, the
    shorter clip held on its last frame. settings: per engine (default: the run's default condition).
    Raises RunFolderError for an object, draw or condition the run does not have."""
    run = Path(run)
    picks = best_and_worst(run, name)
    frames, outcomes, pf, lengths = [], {}, {}, {}
    draw_text = f"draw {draw}" if draw is not None else "the nominal pose and the mean friction"
    for which, grasp_id, p in picks:
        films = [_film(run, name, grasp_id, draw, engine, (settings or {}).get(engine), cache_dir, video)
                 for engine in SIDE_BY_SIDE]
        outcomes[grasp_id] = {e: f.outcome.outcome for e, f in zip(SIDE_BY_SIDE, films)}
        lengths[grasp_id] = {e: len(f.frames) for e, f in zip(SIDE_BY_SIDE, films)}
        pf[grasp_id] = p
        sides = "   |   ".join(f"{e}: {f.outcome.outcome}" for e, f in zip(SIDE_BY_SIDE, films))
        frames += title_card([f"{name}: {which} grasp by P_F", f"grasp {grasp_id}, P_F {p:.2f}, {draw_text}",
                              "left PyBullet, right MuJoCo", sides], 2 * video.width, video.height,
                             title_frames(video))
        frames += side_by_side(films[0].frames, films[1].frames)
    write_mp4(frames, out, video.fps)
    caption = f"{name}, {draw_text}: " + "; ".join(
        f"{which} grasp {g} (P_F {p:.2f}): " + ", ".join(f"{e} {o}" for e, o in outcomes[g].items())
        for which, g, p in picks)
    return ObjectReplay(Path(out), name, tuple(g for _, g, _ in picks), draw, pf, outcomes, lengths, len(frames),
                        caption)


def object_replays(run: str | Path, objects: list[str] | None = None, out_dir: str | Path | None = None,
                   cache_dir: str | Path = DEFAULT_CACHE_DIR, draw: int | None = 0) -> list[tuple[str, Path]]:
    """Per-object replays (:func:`object_replay`) of ``objects`` (default: every object the run simulated, else
    every labelled one) into ``out_dir`` (default RUN/report/videos) as ``<object>_best_worst.mp4``, with
    (caption, path) pairs for the report. A video already there (with its caption beside it, .json) is kept;
    an object that cannot be filmed is logged and skipped, so a sweep's report never fails on one."""
    run = Path(run)
    out_dir = Path(out_dir) if out_dir is not None else run / "report" / "videos"
    if objects is None:
        trials = schema.read(run, schema.TRIALS, required=False)
        objects = sorted(set(trials.object)) or labelled_objects(run)
    made = []
    for name in objects:
        path = out_dir / f"{name}_best_worst.mp4"
        meta = path.with_suffix(".json")
        if path.exists() and meta.exists():
            made.append((json.loads(meta.read_text())["caption"], path))
            continue
        try:
            r = object_replay(run, name, path, cache_dir, draw)
        except RunFolderError as exc:
            log.warning("no per-object replay of %r: %s", name, exc)
            continue
        meta.write_text(json.dumps({"caption": r.caption, "grasps": list(r.grasps), "draw": r.draw,
                                    "outcomes": {str(k): v for k, v in r.outcomes.items()}}, indent=1) + "\n")
        made.append((r.caption, path))
    return made
