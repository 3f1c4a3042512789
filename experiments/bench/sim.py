"""Simulation speed: trials per second per engine on the bundled mug and bunny (lift protocol), scene
built once and reset per trial, with the approach phase (the default) and without it (the old teleport
protocol) side by side; and the share of a sweep's time that goes into convex decomposition (cold: CoACD
runs and its fit is measured, refinements included; cached: read from disk).

    .venv/bin/python -m experiments.bench.sim [--trials 60] [--grasps 12] [--refinements N] [--cache DIR] [--pads box grid]

--pads times each pad model (sim.config.PadSettings) with the approach on the same grasps and draws, the first
one also in the teleport protocol, and prints each against the first.

Single process, single core. Targets (issue 9): 30 held trials/s in MuJoCo, 15 in PyBullet, with the approach.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from experiments.run.objects import load_manifest
from planning.grasp import AntipodalConfig, sample_antipodal
from planning.mesh import PrepareConfig, prepare_file
from planning.noise import NoiseModel, draws_for_grasps
from sim.assets import collision_assets
from sim.config import SimConfig
from sim.gripper_profiles import load_gripper
from sim.session import ENGINES, open_session
from sim.trial import OUTCOMES

TARGETS = {"mujoco": 30.0, "pybullet": 15.0}
OBJECTS = ("mug", "bunny")
# A sweep this size per object decides the decomposition share printed at the end.
SWEEP_GRASPS, SWEEP_DRAWS = 250, 10


def _run(session, grasps, draws, trials: int) -> tuple[int, float, list[float], list[str], float]:
    """Run up to ``trials`` trials: (count, wall s, wall s of each held trial, outcomes, simulated s)."""
    outcomes, sim_time, n, held_wall = [], 0.0, 0, []
    start = time.perf_counter()
    k_count, m_count = draws.shape
    for k in range(k_count):
        for i in range(m_count):
            if n == trials:
                break
            began = time.perf_counter()
            o = session.run(grasps[k], draws.object_pose[k, i], draws.gripper_offset[k, i], draws.friction[k, i])
            if o.outcome == "held":
                held_wall.append(time.perf_counter() - began)
            outcomes.append(o.outcome)
            sim_time += o.sim_time
            n += 1
    return n, time.perf_counter() - start, held_wall, outcomes, sim_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=60, help="trials per engine, object and protocol")
    parser.add_argument("--grasps", type=int, default=12, help="antipodal grasps per object")
    parser.add_argument("--cache", type=Path, default=None,
                        help="a collision cache to reuse (default: a fresh one, so 'cold' times CoACD)")
    parser.add_argument("--refinements", type=int, default=None,
                        help="decomposition refinement rounds (default: the config's); more pieces, slower steps")
    parser.add_argument("--pads", nargs="+", choices=("box", "grid"), default=None,
                        help="pad models to time side by side (default: the config's)")
    args = parser.parse_args()
    sources = {s.name: s for s in load_manifest()}
    approach = SimConfig(protocol="lift")
    pads = args.pads or [approach.pads.model]
    approach = dataclasses.replace(approach, pads=dataclasses.replace(approach.pads, model=pads[0]))
    if args.refinements is not None:
        approach = dataclasses.replace(approach, decomposition=dataclasses.replace(
            approach.decomposition, refinements=args.refinements))
    teleport = dataclasses.replace(approach, timing=dataclasses.replace(approach.timing, approach=False))
    models = [(f"pads={m}", dataclasses.replace(approach, pads=dataclasses.replace(approach.pads, model=m)))
              for m in pads[1:]]
    noise = NoiseModel()
    jaws = load_gripper(approach.gripper).jaw_geometry(approach.timing.approach_standoff)
    rates: dict[tuple[str, str], float] = {}
    decomposition: dict[str, tuple[float, float]] = {}
    print("trials/s: all trials (the outcome mix decides their length); held/s: held trials alone (full length);")
    print("'approach' is the default protocol, 'teleport' the old one without the approach, in the same run")
    print(f"pads: {pads[0]}" + ("; 'pads=...' is the approach with another pad model" if models else ""))
    print(f"{'object':8s} {'engine':9s} {'protocol':9s} {'trials':>6s} {'trials/s':>9s} {'held/s':>8s} {'target':>7s} "
          f"{'ratio':>6s} {'build s':>8s} {'sim s/trial':>11s}  outcomes")
    with tempfile.TemporaryDirectory(prefix="dexsim-bench-") as tmp:
        cache = args.cache or Path(tmp)
        for name in OBJECTS:
            src = sources[name]
            obj = prepare_file(src.path, name, PrepareConfig(scale=src.scale))
            start = time.perf_counter()
            assets = collision_assets(obj, cache, approach.decomposition)
            cold = time.perf_counter() - start
            start = time.perf_counter()
            collision_assets(obj, cache, approach.decomposition)
            decomposition[name] = (cold, time.perf_counter() - start)
            grasps = sample_antipodal(obj, AntipodalConfig(n_grasps=args.grasps, jaws=jaws), seed=0)
            per_grasp = max(1, int(np.ceil(args.trials / len(grasps))))
            draws = draws_for_grasps(noise, 0, name, np.arange(len(grasps)), np.arange(per_grasp))
            for engine in ENGINES:
                held_rates = {}
                for label, config in [("approach", approach), ("teleport", teleport)] + models:
                    start = time.perf_counter()
                    with open_session(engine, obj, assets, config, friction_mean=noise.friction_mean) as session:
                        build = time.perf_counter() - start
                        n, wall, held_wall, outcomes, sim_time = _run(session, grasps, draws, args.trials)
                    rate = n / wall
                    if label == "approach":
                        rates[(name, engine)] = rate
                    held_rates[label] = 1.0 / np.mean(held_wall) if held_wall else float("nan")
                    mix = ", ".join(f"{o} {outcomes.count(o)}" for o in OUTCOMES if outcomes.count(o))
                    print(f"{name:8s} {engine:9s} {label:9s} {n:6d} {rate:9.1f} {held_rates[label]:8.1f} "
                          f"{TARGETS[engine]:7.0f} {held_rates[label] / TARGETS[engine]:6.2f} {build:8.2f} "
                          f"{sim_time / n:11.2f}  {mix}")
                print(f"{'':8s} {engine:9s} held/s approach / teleport: "
                      f"{held_rates['approach'] / held_rates['teleport']:.2f}")
                for label, _ in models:
                    print(f"{'':8s} {engine:9s} held/s {label} / pads={pads[0]}: "
                          f"{held_rates[label] / held_rates['approach']:.2f}")
    print()
    print(f"decomposition and its share of a sweep of {SWEEP_GRASPS} grasps x {SWEEP_DRAWS} draws per object "
          "and engine (both engines, with the approach):")
    print(f"{'object':8s} {'cold s':>8s} {'cached s':>9s} {'cold/cached':>11s} {'trials s':>9s} "
          f"{'share cold':>10s} {'share cached':>12s}")
    for name, (cold, cached) in decomposition.items():
        trials = sum(SWEEP_GRASPS * SWEEP_DRAWS / rates[(name, e)] for e in ENGINES)
        print(f"{name:8s} {cold:8.2f} {cached:9.3f} {cold / max(cached, 1e-9):11.0f} {trials:9.1f} "
              f"{cold / (cold + trials):10.1%} {cached / (cached + trials):12.2%}")


if __name__ == "__main__":
    main()
