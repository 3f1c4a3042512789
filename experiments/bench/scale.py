"""Benchmark: the same sweep with 1 and 2 workers, on the local process pool and on Ray.

A fixed small sweep (8 bundled objects, 16 grasps each, 10 draws per grasp in
both engines: 2,560 trials) runs once to warm the CoACD cache, then once per
(executor, workers) into a fresh folder. Prints each run's simulation
throughput, the 2-worker / 1-worker speed-up per executor, and the task
overhead: the share of worker time not spent inside tasks (dispatch, result
transfer, idle workers at the end).

    .venv/bin/python -m experiments.bench.scale [--objects 8] [--grasps 16]
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from experiments.pipeline.sweep import load_sweep_config, resolve_sources, run_sweep

OBJECTS = ("bunny", "mug", "toy_cube", "duck", "torus", "random_001", "teddy", "soccerball")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--grasps", type=int, default=16)
    parser.add_argument("--draws", type=int, default=10)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="dexsim-scale-"))
    names = ", ".join(f'"{n}"' for n in OBJECTS[: args.objects])
    config_path = work / "scale.toml"
    config_path.write_text(f"""
[objects]
manifest = "{Path(__file__).resolve().parents[2] / 'assets' / 'objects.toml'}"
names = [{names}]
[label]
n_draws = {args.draws}
[label.sampler]
n_grasps = {max(40, args.grasps)}
[selection]
grasps_per_object = {args.grasps}
[simulation]
draws = {args.draws}
trials_per_task = 80
cache_dir = "{work / 'cache'}"
""")
    runs = [("warm-up", "pool", 2), ("pool", "pool", 1), ("pool", "pool", 2), ("ray", "ray", 1), ("ray", "ray", 2)]
    rates: dict[tuple[str, int], float] = {}
    print(f"sweep: {args.objects} objects x {args.grasps} grasps x {args.draws} draws x 2 engines")
    for label, kind, workers in runs:
        out = work / f"{label}-{workers}"
        config, base = load_sweep_config(config_path, [f"executor.kind={kind}", f"executor.workers={workers}"])
        start = time.perf_counter()
        run_sweep(config, resolve_sources(config.objects, base), out, progress=False)
        wall = time.perf_counter() - start
        sim = json.loads((out / "timing.json").read_text())[-1]["simulate"]
        rate = sim["trials"] / sim["wall_seconds"]
        overhead = 1.0 - sim["task_seconds"] / (sim["wall_seconds"] * workers)
        if label != "warm-up":
            rates[(kind, workers)] = rate
        print(f"{label:8s} workers={workers}: {rate:6.1f} trials/s in the simulation stage "
              f"({sim['trials']} trials, {sim['tasks']} tasks, {sim['wall_seconds']:.1f} s; whole sweep "
              f"{wall:.1f} s); worker time outside tasks {overhead:.1%}")
        shutil.rmtree(out / "ray", ignore_errors=True)
    for kind in ("pool", "ray"):
        print(f"speed-up with 2 workers, {kind}: {rates[(kind, 2)] / rates[(kind, 1)]:.2f}x")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
