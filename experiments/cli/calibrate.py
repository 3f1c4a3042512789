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
    return EXIT_OK


def register(sub) -> None:
    from sim.calibration import DIRECTIONS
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
    add_output_options(p)
    p.set_defaults(func=cmd_calibrate)
