"""Replay videos of chosen draws of a sweep: the same trial as in the table, with the camera on."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from experiments.sim_stage import variant_configs
from experiments.label import grasps_from_table
from planning.mesh import load_prepared
from planning.noise import draws_for_grasps
from sim.assets import collision_assets
from sim.session import open_session
from sim.video import VideoConfig, record_trial

VIDEO = VideoConfig(width=480, height=352)


def video_name(row) -> str:
    return f"{row.object}_g{row.grasp_id}_d{row.draw}_{row.engine}_{row.variant}_{row.protocol}.mp4"


def render_draws(run: Path, config, picks: pd.DataFrame, out: Path, cache_dir: Path,
                 video: VideoConfig = VIDEO) -> dict[int, tuple[Path, str]]:
    """Render each picked row (object, grasp_id, draw, engine, variant, protocol) of the run's
    draws table to ``out``; returns {row position: (mp4 path, outcome seen on camera)}.
    Existing videos are kept (names are deterministic), so a rerun renders only what is missing."""
    grasps = pd.read_parquet(run / "grasps.parquet")
    conditions = variant_configs(config)
    out.mkdir(parents=True, exist_ok=True)
    videos = {}
    for pos, row in enumerate(picks.itertuples(index=False)):
        path = out / video_name(row)
        if path.exists():
            videos[pos] = (path, row.outcome)
            continue
        g = grasps[(grasps.object == row.object) & (grasps.grasp_id == row.grasp_id)]
        grasp = grasps_from_table(g)[0]
        draws = draws_for_grasps(config.label.noise, config.label.seed, row.object, [row.grasp_id], [row.draw])
        sim_config = conditions[(row.engine, row.variant, row.protocol)]
        obj = load_prepared(run / "objects" / row.object / "prepared")
        assets = collision_assets(obj, cache_dir, sim_config.decomposition)
        with open_session(row.engine, obj, assets, sim_config, visual=True,
                          friction_mean=config.label.noise.friction_mean) as session:
            outcome, _ = record_trial(session, grasp, draws.object_pose[0, 0], draws.gripper_offset[0, 0],
                                      draws.friction[0, 0], path, video)
        videos[pos] = (path, outcome.outcome)
    return videos
