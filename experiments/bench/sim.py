"""Simulation speed: trials per second per engine on the bundled mug and bunny (lift protocol), scene
built once and reset per trial, and the share of a sweep's time that goes into convex decomposition
(cold: CoACD runs; cached: read from disk).

    .venv/bin/python -m experiments.bench.sim [--trials 60] [--grasps 12]

Single process, single core. Targets (issue 3): 30 trials/s in MuJoCo, 15 in PyBullet.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, this file's folder comes first on sys.path and "sim" would be this file, not the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from experiments.objects import load_manifest  # noqa: E402
from planning.grasp import AntipodalConfig, sample_antipodal  # noqa: E402
from planning.mesh import PrepareConfig, prepare_file  # noqa: E402
from planning.noise import NoiseModel, draws_for_grasps  # noqa: E402
from sim.assets import collision_assets  # noqa: E402
from sim.config import SimConfig  # noqa: E402
from sim.session import ENGINES, open_session  # noqa: E402
from sim.trial import OUTCOMES  # noqa: E402

TARGETS = {"mujoco": 30.0, "pybullet": 15.0}
OBJECTS = ("mug", "bunny")
# A sweep this size per object decides the decomposition share printed at the end.
SWEEP_GRASPS, SWEEP_DRAWS = 250, 10


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=60, help="trials per engine and object")
    parser.add_argument("--grasps", type=int, default=12, help="antipodal grasps per object")
    args = parser.parse_args()
    sources = {s.name: s for s in load_manifest()}
    config = SimConfig(protocol="lift")
    noise = NoiseModel()
    rates: dict[tuple[str, str], float] = {}
    decomposition: dict[str, tuple[float, float]] = {}
    print("trials/s: all trials (the outcome mix decides their length); held/s: held trials alone (full length)")
    print(f"{'object':8s} {'engine':9s} {'trials':>6s} {'trials/s':>9s} {'held/s':>8s} {'target':>7s} {'ratio':>6s} "
          f"{'build s':>8s} {'sim s/trial':>11s}  outcomes")
    with tempfile.TemporaryDirectory(prefix="dexsim-bench-") as tmp:
        cache = Path(tmp)
        for name in OBJECTS:
            src = sources[name]
            obj = prepare_file(src.path, name, PrepareConfig(scale=src.scale))
            start = time.perf_counter()
            assets = collision_assets(obj, cache, config.decomposition)
            cold = time.perf_counter() - start
            start = time.perf_counter()
            collision_assets(obj, cache, config.decomposition)
            decomposition[name] = (cold, time.perf_counter() - start)
            grasps = sample_antipodal(obj, AntipodalConfig(n_grasps=args.grasps), seed=0)
            per_grasp = max(1, int(np.ceil(args.trials / len(grasps))))
            draws = draws_for_grasps(noise, 0, name, np.arange(len(grasps)), np.arange(per_grasp))
            for engine in ENGINES:
                start = time.perf_counter()
                with open_session(engine, obj, assets, config) as session:
                    build = time.perf_counter() - start
                    outcomes, sim_time, n, held_wall = [], 0.0, 0, []
                    start = time.perf_counter()
                    for k in range(len(grasps)):
                        for i in range(per_grasp):
                            if n == args.trials:
                                break
                            began = time.perf_counter()
                            o = session.run(grasps[k], draws.object_pose[k, i], draws.gripper_offset[k, i],
                                            draws.friction[k, i])
                            if o.outcome == "held":
                                held_wall.append(time.perf_counter() - began)
                            outcomes.append(o.outcome)
                            sim_time += o.sim_time
                            n += 1
                    wall = time.perf_counter() - start
                rate = n / wall
                rates[(name, engine)] = rate
                mix = ", ".join(f"{o} {outcomes.count(o)}" for o in OUTCOMES if outcomes.count(o))
                held_rate = 1.0 / np.mean(held_wall) if held_wall else float("nan")
                print(f"{name:8s} {engine:9s} {n:6d} {rate:9.1f} {held_rate:8.1f} {TARGETS[engine]:7.0f} "
                      f"{rate / TARGETS[engine]:6.2f} {build:8.2f} {sim_time / n:11.2f}  {mix}")
    print()
    print(f"decomposition and its share of a sweep of {SWEEP_GRASPS} grasps x {SWEEP_DRAWS} draws per object "
          "and engine (both engines):")
    print(f"{'object':8s} {'cold s':>8s} {'cached s':>9s} {'cold/cached':>11s} {'trials s':>9s} "
          f"{'share cold':>10s} {'share cached':>12s}")
    for name, (cold, cached) in decomposition.items():
        trials = sum(SWEEP_GRASPS * SWEEP_DRAWS / rates[(name, e)] for e in ENGINES)
        print(f"{name:8s} {cold:8.2f} {cached:9.3f} {cold / max(cached, 1e-9):11.0f} {trials:9.1f} "
              f"{cold / (cold + trials):10.1%} {cached / (cached + trials):12.2%}")


if __name__ == "__main__":
    main()
