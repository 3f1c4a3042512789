"""`dexsim report RUN`: film a run's most surprising trials (and per-object replays), then write its page."""

from __future__ import annotations

from pathlib import Path

from experiments.pipeline.pinned import RUN_KIND, simulation_of_run
from experiments.pipeline.simulate import SimulationConfig
from experiments.report.page import build_report
from experiments.report.videos import DEMO_OBJECTS, filmed_object_replays, object_replays, surprising_videos
from experiments.run import schema
from experiments.run.store import RunStore


def report_run(folder: str | Path, bootstrap: int = 1000, videos: int = 0, best_and_worst: bool = False,
               cache_dir: str | Path | None = None, object_videos: bool = False) -> Path:
    """Film the run's most surprising trials and, if asked, per-object replays (their best and worst
    grasps, both engines side by side) of a few objects (best_and_worst) or of every one (object_videos),
    then write its report; the folder is locked meanwhile. Returns the page's path."""
    simulation = simulation_of_run(folder)
    cache = Path(cache_dir or (simulation.cache_dir if simulation else SimulationConfig().cache_dir)).resolve()
    timing = simulation.settings.timing if simulation else None
    with RunStore(folder, RUN_KIND, {}) as store:
        replays = filmed_object_replays(store.folder)
        if simulation and (best_and_worst or object_videos):
            simulated = sorted(set(schema.read(store.folder, schema.TRIALS).object))
            names = simulated if object_videos else ([n for n in DEMO_OBJECTS if n in simulated] or simulated[:2])
            replays = object_replays(store.folder, names, cache_dir=cache)
        films = surprising_videos(store.folder, videos, cache) if simulation else []
        return build_report(store.folder, reps=bootstrap, videos=films, object_videos=replays,
                            slip_bound=timing.max_slip if timing else None,
                            rotation_bound=timing.max_rotation if timing else None)
