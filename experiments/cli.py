"""The `dexsim` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments.config import ConfigError, apply_overrides, build, load_toml
from experiments.objects import BUNDLED_MANIFEST, load_manifest, sources_from_paths
from experiments.store import RunMismatchError
from sim.gripper import GripperError

EXIT_OK, EXIT_FAILURES, EXIT_USAGE = 0, 1, 2


def _error(message: str) -> None:
    print(f"dexsim: error: {message}", file=sys.stderr)


def _label_config(args):
    from experiments.label import LabelConfig
    mapping = load_toml(args.config) if args.config else {}
    explicit = []
    if args.grasps is not None:
        explicit.append(f"sampler.n_grasps={args.grasps}")
    if args.draws is not None:
        explicit.append(f"n_draws={args.draws}")
    if args.seed is not None:
        explicit.append(f"seed={args.seed}")
    mapping = apply_overrides(mapping, explicit + list(args.set))
    config = build(LabelConfig, mapping)
    if args.gripper:
        # The jaw opening and the pad and palm boxes come from the gripper's profile.
        import dataclasses

        from sim.gripper import load_gripper
        spec = load_gripper(args.gripper)
        config = dataclasses.replace(
            config, prepare=dataclasses.replace(config.prepare, gripper_width=spec.max_opening),
            sampler=dataclasses.replace(config.sampler, jaws=spec.jaw_geometry()))
    return config


def _print_label_summary(run, out) -> None:
    import pandas as pd
    rows = [r for r in run.rows if r["status"] == "ok"]
    if rows:
        df = pd.DataFrame(rows)
        df["size_mm"] = [f"{r['extent_x'] * 1e3:.0f}x{r['extent_y'] * 1e3:.0f}x{r['extent_z'] * 1e3:.0f}"
                         for r in rows]
        df["mass_g"] = df["mass"] * 1e3
        cols = ["object", "size_mm", "faces", "watertight", "mass_g", "n_grasps", "pf_mean", "pf_max"]
        if "seconds" in df:
            cols.append("seconds")
        print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}"), file=out)
    for r in run.failures:
        print(f"failed: {r['source']}: {r['reason']}", file=out)
    print(f"labels written to {run.folder}", file=out)


def cmd_label(args) -> int:
    from experiments.label import label_run
    if not args.meshes and not args.manifest:
        _error("give mesh files or folders, or --manifest FILE (the bundled one is " f"{BUNDLED_MANIFEST})")
        return EXIT_USAGE
    config = _label_config(args)
    sources = load_manifest(args.manifest) if args.manifest else []
    sources += sources_from_paths(args.meshes, scale=args.scale)
    run = label_run(sources, config, args.out, progress=not args.quiet)
    for r in run.failures:
        _error(f"{r['source']}: {r['reason']}")
    _print_label_summary(run, sys.stdout)
    return EXIT_FAILURES if run.failures else EXIT_OK


def cmd_demo(args) -> int:
    """The main job on the bundled objects: a small sweep in both engines, videos, the report."""
    import pandas as pd

    from experiments.sweep import DEMO_CONFIG, best_and_worst_videos, sweep_and_report
    store, page = sweep_and_report(DEMO_CONFIG, [], args.out, not args.quiet, extra_videos=best_and_worst_videos)
    objects = pd.read_parquet(store.folder / "objects.parquet")
    for r in objects[objects.status != "ok"].itertuples():
        print(f"not used: {r.source}: {r.reason}")
    summary = pd.read_csv(page.parent / "summary.csv")
    cols = ["engine", "grasps", "draws", "success_rate", "mean_pf", "spearman", "auc_pf", "kappa_closure"]
    print(summary[cols].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(f"report: {page}")
    return EXIT_OK


def cmd_objects(args) -> int:
    for s in load_manifest(args.manifest):
        print(f"{s.name:14s} {s.category:10s} scale {s.scale:<6g} {s.path}")
    return EXIT_OK


def _add_label_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grasps", type=int, help="antipodal candidates per object (default 250)")
    p.add_argument("--draws", type=int, help="Monte Carlo draws per grasp for P_F (default 100)")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument("--gripper", help="plan for this gripper profile (assets/grippers: pr2 (default), franka, "
                                     "robotiq_2f85, or a TOML path): its opening and pad and palm boxes")
    p.add_argument("--config", type=Path, help="TOML file with label settings")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key, e.g. --set noise.object_rotation=0.2 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dexsim",
        description="Plan robust parallel-jaw grasps the Dex-Net 1.0 way (P_F by Monte Carlo) "
                    "and check them in PyBullet and MuJoCo.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("label", help="sample antipodal grasps on meshes and label P_F and epsilon",
                       description="Prepare each mesh (clean, principal frame, SDF), sample antipodal "
                                   "candidates and label their probability of force closure under "
                                   "pose and friction noise. Writes Parquet tables to --out.")
    p.add_argument("meshes", nargs="*", help="mesh files (OBJ, STL, PLY, OFF, GLB) or folders of them")
    p.add_argument("--manifest", type=Path, help=f"TOML list of objects (bundled: {BUNDLED_MANIFEST})")
    p.add_argument("--scale", type=float, default=1.0, help="file units to metres for MESH arguments (default 1)")
    p.add_argument("--out", type=Path, default=Path("results/label"), help="output folder (default results/label)")
    _add_label_options(p)
    p.set_defaults(func=cmd_label)

    p = sub.add_parser("demo", help="run the main job on the bundled objects",
                       description="Sweep the bundled pybullet_data objects (experiments/configs/demo.toml): "
                                   "label P_F, execute a stratified sample of grasps in PyBullet and MuJoCo "
                                   "under the same draws, film the best and worst grasps, write the report.")
    p.add_argument("--out", type=Path, default=Path("results/demo"), help="output folder (default results/demo)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("objects", help="list the bundled objects")
    p.add_argument("--manifest", type=Path, default=BUNDLED_MANIFEST)
    p.set_defaults(func=cmd_objects)

    # Subcommands defined beside the code they run: each module has register(subparsers).
    for register in _command_registrars():
        register(sub)
    return parser


def _command_registrars():
    """register(subparsers) functions of the command modules (imported lazily by their commands)."""
    from experiments import converge, db, report, simulate, sweep
    return [sweep.register, report.register, db.register, converge.register, simulate.register]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return args.func(args)
    except (ConfigError, RunMismatchError, GripperError) as exc:
        _error(str(exc))
        return EXIT_USAGE
    except KeyboardInterrupt:
        _error("interrupted; run the same command again to resume")
        return 130


if __name__ == "__main__":
    sys.exit(main())
