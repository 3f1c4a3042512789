"""`dexsim calibrate`: does each engine hold a box exactly when friction says it should?"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.cli.common import EXIT_OK, add_output_options, add_set_option, positive_float
from experiments.run.config import apply_overrides, build, load_toml

# The targets: the measured holding threshold within this band of the prediction, and
# the slip at 3x the prediction under this many metres.
RATIO_BAND = (0.9, 1.15)
MAX_SLIP_AT_3X = 0.005
# The torque test's targets (issue 16): the largest offset held within this band of the pads' closed form, the
# two engines within TORQUE_ENGINE_BAND of each other, and a light object at the rated force sinking less than
# LIGHT_MAX_PENETRATION into the pads, never through them.
TORQUE_BAND = (0.85, 1.15)
TORQUE_ENGINE_BAND = 0.15
LIGHT_MAX_PENETRATION = 0.001


def cmd_calibrate(args) -> int:
    from sim.calibration import holding_thresholds
    from sim.config import SimConfig
    settings = build(SimConfig, apply_overrides(load_toml(args.config) if args.config else {}, list(args.set)))
    rows = holding_thresholds(engines=tuple(args.engines), directions=tuple(args.directions),
                     multiples=tuple(args.multiples), friction=args.friction, mass=args.mass, config=settings,
                     cache_dir=args.cache)
    first = rows[0]
    print(f"a {first.mass:g} kg box grasped through its centre of mass, object-finger friction {first.friction:g}, "
          f"gripper {settings.gripper}: predicted holding force m (g + a) / (2 mu) = {first.predicted_force:.2f} N "
          f"per finger (lift acceleration a = {first.acceleration:.2f} m/s^2; {first.static_force:.2f} N without it)")
    head = f"{'engine':9s} {'direction':9s} {'threshold':>10s} {'ratio':>6s}  " + "  ".join(
        f"{'at ' + format(m, 'g') + 'x: slip, rotation':>28s}" for m in first.multiples) + "  within target"
    print(head)
    for r in rows:
        at = "  ".join(f"{('held' if h else o):>9s} {s * 1e3:6.2f} mm {np.degrees(a):5.1f} deg"
                       for h, o, s, a in zip(r.held, r.outcomes, r.slip, r.rotation))
        ok_ratio = RATIO_BAND[0] <= r.threshold_ratio <= RATIO_BAND[1]
        slip3 = [s for m, s in zip(r.multiples, r.slip) if m == 3.0]
        ok_slip = all(s < MAX_SLIP_AT_3X for s in slip3)
        verdict = "yes" if ok_ratio and ok_slip else (f"no ({r.detail})" if r.detail else "no")
        print(f"{r.engine:9s} {r.direction:9s} {r.threshold_force:8.2f} N {r.threshold_ratio:6.3f}  {at}  {verdict}")
    print(f"target: threshold ratio in [{RATIO_BAND[0]}, {RATIO_BAND[1]}], slip at 3x under "
          f"{MAX_SLIP_AT_3X * 1e3:g} mm; docs/sim.md explains the protocol")
    if args.torque:
        print()
        print_torque(settings, tuple(args.engines), args.friction, args.cache, tuple(args.torque_cases))
    return EXIT_OK


def print_torque(settings, engines: tuple[str, ...], friction: float, cache, cases: tuple[str, ...]) -> None:
    """The torque test's table: one line per case, the engines side by side, and the light objects."""
    from sim.calibration import held_offsets
    rows = held_offsets(engines=engines, friction=friction, config=settings, cache_dir=cache, cases=cases)
    print(f"torque test (pads: {settings.pads.model}): the largest centre-of-mass offset held in a static hold, "
          f"against uniform pressure over the seated patch (planning.limit_surface), friction {friction:g}")
    keyed = {(r.case, r.multiple, r.rated, r.engine): r for r in rows if r.case != "light"}
    cases = list(dict.fromkeys((r.case, r.multiple, r.rated) for r in rows if r.case != "light"))
    head = f"{'case':14s} {'load':>11s} {'force':>7s} {'closed form':>11s}" + "".join(
        f" {e + ' mm':>12s} {'ratio':>6s}" for e in engines) + f" {'engines':>8s} {'pen mm':>7s}  within target"
    print(head)
    for case, k, rated in cases:
        line = f"{case:14s} {(f'rated {k:g}x' if rated else f'{k:g}x'):>11s}"
        got = [keyed.get((case, k, rated, e)) for e in engines]
        first = next(r for r in got if r is not None)
        line += f" {first.grip_force:5.1f} N {first.reference * 1e3:8.2f} mm"
        ok = True
        for r in got:
            line += f" {r.offset * 1e3:12.2f} {r.ratio:6.3f}" if r else f" {'-':>12s} {'-':>6s}"
            ok &= r is not None and TORQUE_BAND[0] <= r.ratio <= TORQUE_BAND[1] and not r.detail
        ratios = [r.offset for r in got if r is not None]
        engine_ratio = ratios[0] / ratios[1] if len(ratios) == 2 else float("nan")
        ok &= len(ratios) < 2 or abs(engine_ratio - 1.0) <= TORQUE_ENGINE_BAND
        pen = max((r.max_penetration for r in got if r is not None), default=float("nan"))
        details = "; ".join(f"{r.engine}: {r.detail}" for r in got if r is not None and r.detail)
        note = f" ({details})" if details else ""
        line += f" {engine_ratio:8.3f} {pen * 1e3:7.2f}  {'yes' if ok else 'no'}{note}"
        print(line)
    light = [r for r in rows if r.case == "light"]
    if light:
        print(f"{'light cube':14s} {'mass':>6s} {'force':>7s} {'engine':>9s} {'outcome':>9s} {'pen mm':>7s} "
              f"{'gap mm':>7s} {'side mm':>8s}  within target")
    for r in light:
        ok = r.outcome == "held" and not r.pass_through and r.max_penetration < LIGHT_MAX_PENETRATION
        print(f"{'':14s} {r.mass * 1e3:4.0f} g {r.grip_force:5.1f} N {r.engine:>9s} {r.outcome:>9s} "
              f"{r.max_penetration * 1e3:7.2f} {r.closed_gap * 1e3:7.2f} {r.width * 1e3:8.2f}  "
              f"{'yes' if ok else 'no'}{(' (' + r.detail + ')') if r.detail else ''}")
    print(f"target: ratio in [{TORQUE_BAND[0]}, {TORQUE_BAND[1]}], engines within {TORQUE_ENGINE_BAND:.0%} of each "
          f"other, light cubes held with no pass-through and under {LIGHT_MAX_PENETRATION * 1e3:g} mm of penetration")


def register(sub) -> None:
    from sim.calibration import DIRECTIONS, TORQUE_CASES
    from sim.session import ENGINES
    p = sub.add_parser("calibrate", help="friction and grip-force calibration of both engines",
                       description="Grasp a box of known mass through its centre of mass, sweep the grip force, and "
                                   "print per engine and grasp direction the smallest force that holds it, as a ratio "
                                   "to the prediction m (g + a) / (2 mu) (a: the lift's peak acceleration), and the "
                                   "slip and rotation at multiples of it.")
    p.add_argument("--engines", nargs="+", choices=list(ENGINES), default=list(ENGINES))
    p.add_argument("--directions", nargs="+", choices=list(DIRECTIONS), default=list(DIRECTIONS))
    p.add_argument("--multiples", nargs="+", type=positive_float, default=[1.5, 3.0],
                   help="grip forces to report slip and rotation at, as multiples of the prediction (default 1.5 3)")
    p.add_argument("--friction", type=positive_float, default=0.5, help="object-finger friction (default 0.5)")
    p.add_argument("--mass", type=positive_float, default=1.0, help="the box's mass in kg (default 1)")
    p.add_argument("--config", type=Path, help="TOML with simulation settings (sim.config.SimConfig)")
    add_set_option(p, "gripper=franka --set bullet.solver_iterations=150")
    p.add_argument("--cache", type=Path, help="collision-asset cache folder (default: a temporary one)")
    p.add_argument("--torque", action="store_true",
                   help="also the torque test: off-centre boxes (top and side, 1.5x, 3x and the rated force), "
                        "cylinders twisted on their line contacts (top and side, 1.5x and 3x), a rolled cylinder and "
                        "light cubes at the rated force, against the pads' closed form")
    p.add_argument("--torque-cases", nargs="+", choices=list(TORQUE_CASES), default=list(TORQUE_CASES),
                   help="the torque test's cases (default all)")
    add_output_options(p)
    p.set_defaults(func=cmd_calibrate)
