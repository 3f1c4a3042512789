"""Simulation speed: held trials per second per engine on the bundled mug and bunny (lift protocol, with
the approach), scene built once and reset per trial, measured side by side in one run:

- the default protocol against the same protocol stepping every control period of free travel
  (``timing.skip_free_travel = False``, the code before the skip), with the outcomes that differ;
- the physics-only limit: held trials per second if nothing but the engine's step took time (the time
  inside ``Engine.step``), and the share of it the full trial reaches;
- a convergence table: each engine's outcomes at its default timestep and at coarser ones against a finer
  reference on the same draws (flips: per-draw outcomes that differ), with the held rate and held/s;
- the share of a sweep's time that goes into convex decomposition (cold: CoACD runs and its fit is
  measured, refinements included; cached: read from disk).

    .venv/bin/python -m experiments.bench.sim [--trials 60] [--grasps 12] [--objects mug bunny] [--cache DIR]
                                              [--pads box grid]

--pads times each pad model (PAD_MODELS: box, grid, grid_cell_noslip) on the same grasps and draws in the
same run, the first one in every table, the others in the default protocol against it.

Single process, single core. Targets (issue 18): 60 held trials/s in MuJoCo, 30 in PyBullet, with the approach.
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

TARGETS = {"mujoco": 60.0, "pybullet": 30.0}
OBJECTS = ("mug", "bunny")
# The pad models --pads times (docs/sim.md, "Pad contact model"): the box pads, the grid, and the grid with
# each sphere a cell's torsion and MuJoCo's no-slip post-solver (the candidate that meets every torque row
# in MuJoCo).
PAD_MODELS = {"box": {"model": "box"}, "grid": {"model": "grid"},
              "grid_cell_noslip": {"model": "grid", "torsion": "cell", "noslip_iterations": 10}}


def _with_pads(config: SimConfig, name: str) -> SimConfig:
    """config with the pad model PAD_MODELS[name]."""
    settings = dict(PAD_MODELS[name])
    noslip = settings.pop("noslip_iterations", config.mujoco.noslip_iterations)
    return dataclasses.replace(config, pads=dataclasses.replace(config.pads, **settings),
                               mujoco=dataclasses.replace(config.mujoco, noslip_iterations=noslip))
# A sweep this size per object decides the decomposition share printed at the end.
SWEEP_GRASPS, SWEEP_DRAWS = 250, 10
# Timesteps tried per engine, and the finer one each is compared with.
TIMESTEPS = {"mujoco": (0.002, 0.003, 0.004), "pybullet": (1.0 / 240.0,)}
REFERENCE_STEP = {"mujoco": 0.001, "pybullet": 1.0 / 480.0}


@dataclasses.dataclass
class Timing:
    """One configuration's trials: their outcomes and where the wall time of the held ones went."""
    outcomes: list[str]
    wall: float                   # s, every trial
    held_wall: list[float]        # s, each held trial
    held_step: list[float]        # s inside Engine.step, each held trial

    def held_per_s(self) -> float:
        return 1.0 / np.mean(self.held_wall) if self.held_wall else float("nan")

    def physics_per_s(self) -> float:
        return 1.0 / np.mean(self.held_step) if self.held_step else float("nan")

    def mix(self) -> str:
        return ", ".join(f"{o} {self.outcomes.count(o)}" for o in OUTCOMES if self.outcomes.count(o))


def _timed_steps(engine) -> list[float]:
    """Wrap ``engine.step`` so the time spent inside it accumulates in the returned one-item list."""
    step, spent = engine.step, [0.0]

    def timed(n):
        began = time.perf_counter()
        step(n)
        spent[0] += time.perf_counter() - began
    engine.step = timed
    return spent


def _run(engine: str, obj, assets, config: SimConfig, friction_mean: float, grasps, draws, trials: int) -> Timing:
    """Up to ``trials`` trials of ``draws`` in one session built once."""
    timing = Timing([], 0.0, [], [])
    with open_session(engine, obj, assets, config, friction_mean=friction_mean) as session:
        spent = _timed_steps(session.engine)
        start = time.perf_counter()
        for k in range(draws.shape[0]):
            for i in range(draws.shape[1]):
                if len(timing.outcomes) == trials:
                    break
                began, stepped = time.perf_counter(), spent[0]
                o = session.run(grasps[k], draws.object_pose[k, i], draws.gripper_offset[k, i], draws.friction[k, i])
                if o.outcome == "held":
                    timing.held_wall.append(time.perf_counter() - began)
                    timing.held_step.append(spent[0] - stepped)
                timing.outcomes.append(o.outcome)
        timing.wall = time.perf_counter() - start
    return timing


def _with_timestep(config: SimConfig, engine: str, step: float) -> SimConfig:
    if engine == "mujoco":
        return dataclasses.replace(config, mujoco=dataclasses.replace(config.mujoco, timestep=step))
    return dataclasses.replace(config, bullet=dataclasses.replace(config.bullet, timestep=step))


def _flips(a: list[str], b: list[str]) -> float:
    return float(np.mean([(x == "held") != (y == "held") for x, y in zip(a, b)]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=60, help="trials per engine, object and configuration")
    parser.add_argument("--grasps", type=int, default=12, help="antipodal grasps per object")
    parser.add_argument("--objects", nargs="+", default=list(OBJECTS), help="bundled objects to time")
    parser.add_argument("--cache", type=Path, default=None,
                        help="a collision cache to reuse (default: a fresh one, so 'cold' times CoACD)")
    parser.add_argument("--no-convergence", action="store_true", help="leave out the timestep table")
    parser.add_argument("--pads", nargs="+", choices=list(PAD_MODELS), default=None,
                        help="pad models to time side by side (default: the config's)")
    args = parser.parse_args()
    sources = {s.name: s for s in load_manifest()}
    default = SimConfig(protocol="lift")
    pads = args.pads or [default.pads.model]
    default = _with_pads(default, pads[0])
    models = [(f"pads={m}", _with_pads(default, m)) for m in pads[1:]]
    stepping = dataclasses.replace(default, timing=dataclasses.replace(default.timing, skip_free_travel=False))
    noise = NoiseModel()
    jaws = load_gripper(default.gripper).jaw_geometry(default.timing.approach_standoff)
    rates: dict[tuple[str, str], float] = {}
    decomposition: dict[str, tuple[float, float]] = {}
    convergence: list[str] = []
    print("held/s: held trials alone (the full protocol); physics: held/s if only Engine.step took time;")
    print("'skip' is the default (free travel not stepped), 'step all' steps every control period, same run")
    print(f"pads: {pads[0]}" + ("; 'pads=...' is the default protocol with another pad model" if models else ""))
    print(f"{'object':8s} {'engine':9s} {'protocol':9s} {'trials':>6s} {'trials/s':>9s} {'held/s':>7s} "
          f"{'physics':>8s} {'share':>6s} {'target':>7s} {'ratio':>6s}  outcomes")
    with tempfile.TemporaryDirectory(prefix="dexsim-bench-") as tmp:
        cache = args.cache or Path(tmp)
        for name in args.objects:
            src = sources[name]
            obj = prepare_file(src.path, name, PrepareConfig(scale=src.scale))
            start = time.perf_counter()
            assets = collision_assets(obj, cache, default.decomposition)
            cold = time.perf_counter() - start
            start = time.perf_counter()
            collision_assets(obj, cache, default.decomposition)
            decomposition[name] = (cold, time.perf_counter() - start)
            grasps = sample_antipodal(obj, AntipodalConfig(n_grasps=args.grasps, jaws=jaws), seed=0)
            per_grasp = max(1, int(np.ceil(args.trials / len(grasps))))
            draws = draws_for_grasps(noise, 0, name, np.arange(len(grasps)), np.arange(per_grasp))
            run = dict(obj=obj, assets=assets, friction_mean=noise.friction_mean, grasps=grasps, draws=draws,
                       trials=args.trials)
            for engine in ENGINES:
                timings = {label: _run(engine, config=config, **run)
                           for label, config in [("skip", default), ("step all", stepping)] + models}
                for label, t in timings.items():
                    n = len(t.outcomes)
                    held = t.held_per_s()
                    print(f"{name:8s} {engine:9s} {label:9s} {n:6d} {n / t.wall:9.1f} {held:7.1f} "
                          f"{t.physics_per_s():8.1f} {held / t.physics_per_s():6.2f} {TARGETS[engine]:7.0f} "
                          f"{held / TARGETS[engine]:6.2f}  {t.mix()}")
                skip, full = timings["skip"], timings["step all"]
                rates[(name, engine)] = len(skip.outcomes) / skip.wall
                print(f"{'':8s} {engine:9s} skip / step all: held/s {skip.held_per_s() / full.held_per_s():.2f}, "
                      f"held outcome flips {_flips(skip.outcomes, full.outcomes):.1%}")
                for label, _ in models:
                    other = timings[label]
                    print(f"{'':8s} {engine:9s} {label} / pads={pads[0]}: held/s "
                          f"{other.held_per_s() / skip.held_per_s():.2f}, held outcome flips "
                          f"{_flips(other.outcomes, skip.outcomes):.1%}")
                if args.no_convergence:
                    continue
                reference = _run(engine, config=_with_timestep(default, engine, REFERENCE_STEP[engine]), **run)
                for step in TIMESTEPS[engine]:
                    t = skip if step == _default_step(default, engine) else \
                        _run(engine, config=_with_timestep(default, engine, step), **run)
                    convergence.append(
                        f"{name:8s} {engine:9s} {step * 1e3:8.2f} {REFERENCE_STEP[engine] * 1e3:8.2f} "
                        f"{_flips(t.outcomes, reference.outcomes):7.1%} "
                        f"{t.outcomes.count('held') / len(t.outcomes):7.2f} "
                        f"{reference.outcomes.count('held') / len(reference.outcomes):7.2f} {t.held_per_s():7.1f}")
    if convergence:
        print()
        print("convergence: the same draws at a timestep and at a finer reference (flips: per-draw held/not "
              "held that differ; the noise floor of a 1 um nudge to the start is about 1 %)")
        print(f"{'object':8s} {'engine':9s} {'step ms':>8s} {'ref ms':>8s} {'flips':>7s} {'held':>7s} "
              f"{'ref held':>7s} {'held/s':>7s}")
        print("\n".join(convergence))
    print()
    print(f"decomposition and its share of a sweep of {SWEEP_GRASPS} grasps x {SWEEP_DRAWS} draws per object "
          "and engine (both engines, with the approach):")
    print(f"{'object':8s} {'cold s':>8s} {'cached s':>9s} {'cold/cached':>11s} {'trials s':>9s} "
          f"{'share cold':>10s} {'share cached':>12s}")
    for name, (cold, cached) in decomposition.items():
        trials = sum(SWEEP_GRASPS * SWEEP_DRAWS / rates[(name, e)] for e in ENGINES)
        print(f"{name:8s} {cold:8.2f} {cached:9.3f} {cold / max(cached, 1e-9):11.0f} {trials:9.1f} "
              f"{cold / (cold + trials):10.1%} {cached / (cached + trials):12.2%}")


def _default_step(config: SimConfig, engine: str) -> float:
    return config.mujoco.timestep if engine == "mujoco" else config.bullet.timestep


if __name__ == "__main__":
    main()
