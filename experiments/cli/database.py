"""The database commands (db build, info, neighbours) and the convergence experiments (converge)."""

from __future__ import annotations

import collections
import json
from pathlib import Path

from experiments.cli.common import (EXIT_FAILURES, EXIT_OK, EXIT_USAGE, add_output_options, add_set_option, error,
                                    positive_int, relative, reporter)
from experiments.config import apply_overrides, build, load_toml


def cmd_build(args) -> int:
    from experiments.db_build import build_config, build_database
    from planning.database import DATABASE_FILE
    overrides = list(args.set) + ([f"executor.workers={args.workers}"] if args.workers is not None else [])
    config = build_config(apply_overrides(load_toml(args.config) if args.config else {}, overrides))
    result = build_database(config, args.out, reporter(args), progress=not args.quiet)
    for p in result.failures:
        error(f"{p.source}: {p.reason}")
    for f in result.crashed:
        error(f"building {f.labels.get('object', f.task)} failed after {f.attempts} attempts: {f.error}")
    if result.report is None:
        error(f"no object could be labelled; no database written in {relative(result.folder)}")
        return EXIT_FAILURES
    r = result.report
    print(f"database: {relative(result.folder / DATABASE_FILE)}: {result.n_objects} objects, "
          f"{len(result.failures)} failed")
    print(f"shape: 1-NN category accuracy of {r.n_held_out} held-out objects against {r.n_train} training "
          f"objects: psi (MV-CNN + PCA) {r.psi_accuracy:.1%}, D2 {r.d2_accuracy:.1%}; training {r.seconds:.0f} s")
    print("seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in result.seconds.items()))
    return EXIT_FAILURES if result.failures or result.crashed else EXIT_OK


def cmd_info(args) -> int:
    from experiments.converge import open_database
    with open_database(args.db) as db:
        counts = collections.Counter(db.categories)
        report = json.loads(db.attrs.get("shape_report", "{}"))
        print(f"{db.path}: schema {db.attrs['schema_version']}, {len(db)} objects, {len(db.failures)} failed, "
              f"seed {db.seed}, {db.config.n_draws} draws per grasp")
        for cat, n in sorted(counts.items()):
            print(f"  {cat:14s} {n}")
        if report:
            print(f"shape: held-out 1-NN accuracy psi {report['psi_accuracy']:.1%}, D2 {report['d2_accuracy']:.1%}")
        for name, reason in db.failures.items():
            print(f"failed: {name}: {reason}")
    return EXIT_OK


def cmd_neighbours(args) -> int:
    from experiments.converge import open_database
    with open_database(args.db) as db:
        try:
            rows = db.neighbours(args.name, args.n, among=db.names[:args.among_first] if args.among_first else None)
        except KeyError as exc:
            error(exc.args[0])
            return EXIT_USAGE
        print(f"{args.name} ({db.category(args.name)}):")
        for name, d in rows:
            print(f"  {name:20s} {db.category(name):14s} {d:.4g}")
    return EXIT_OK


def cmd_converge(args) -> int:
    from experiments.converge import ConvergeConfig, method_label, run_converge
    overrides = list(args.set) + ([f"executor.workers={args.workers}"] if args.workers is not None else [])
    config = build(ConvergeConfig, apply_overrides(load_toml(args.config), overrides))
    out = args.out or Path("results") / "converge" / Path(args.config).stem
    result = run_converge(config, out, reporter(args), progress=not args.quiet)
    rows = [r for r in result.iterations if r["rule"] == "lcb" and r["group"] in ("known categories", "novel categories")]
    if rows:
        print(f"{'group':18s} {'method':50s} {'iter 1':>7s} {'final':>7s} {'to 90%':>7s} {'to 95%':>7s} "
              f"{'to TS final':>11s} {'speed-up':>8s}")
        for r in sorted(rows, key=lambda r: (r["group"], config.methods.index(r["method"]))):
            print(f"{r['group']:18s} {method_label(r['method']):50s} {r['first']:7.3f} {r['final']:7.3f} "
                  f"{r['iterations_to_90']:7d} {r['iterations_to_95']:7d} "
                  f"{r.get('iterations_to_thompson_final', -1):11d} {r.get('speedup_vs_thompson', float('nan')):8.2f}")
    for method, t in result.targets.items():
        print(f"target, {method_label(method)}, known categories: normalised P_F at iteration 1 "
              f"{t['first_iteration']:.3f} (target 0.90), speed-up over Thompson sampling "
              f"{t.get('speedup_vs_thompson', float('nan')):.2f}x (target 2x)")
    for note in result.notes:
        print(f"note: {note}")
    for f in result.failures:
        error(f"{f.stage} of {f.labels.get('object', '')} {f.labels.get('variant', '')} failed after "
              f"{f.attempts} attempts: {f.error}")
    print(f"results written to {relative(result.folder)} ({result.seconds:.0f} s); -1 means never reached")
    return EXIT_FAILURES if result.failures else EXIT_OK


def register(sub) -> None:
    p = sub.add_parser("db", help="build and query the prior-object grasp database",
                       description="The Dex-Net prior-object database: corpus + random_urdfs objects with labelled "
                                   "grasps, features and MV-CNN shape descriptors.")
    dbsub = p.add_subparsers(dest="db_command", metavar="SUBCOMMAND", required=True)
    b = dbsub.add_parser("build", help="build, resume or grow a database (parallel, resumable)")
    b.add_argument("--out", type=Path, default=Path("results/db"), help="database folder (default results/db)")
    b.add_argument("--config", type=Path, help="TOML with [database], [objects], [executor] and held_out settings")
    add_set_option(b, "objects.per_category=5 --set database.n_draws=50")
    b.add_argument("--workers", type=positive_int, help="worker processes (default: all cores)")
    add_output_options(b)
    b.set_defaults(func=cmd_build)
    i = dbsub.add_parser("info", help="summarise a database")
    i.add_argument("db", type=Path, nargs="?", default=Path("results/db"), help="database folder or file")
    add_output_options(i)
    i.set_defaults(func=cmd_info)
    n = dbsub.add_parser("neighbours", help="nearest objects of a stored object in psi space")
    n.add_argument("db", type=Path, help="database folder or file")
    n.add_argument("name", help="object name, e.g. bottle_0003")
    n.add_argument("-n", type=positive_int, default=10, help="how many (default 10)")
    n.add_argument("--among-first", type=positive_int, help="search only the first N objects of the database")
    add_output_options(n)
    n.set_defaults(func=cmd_neighbours)

    p = sub.add_parser(
        "converge", help="bandit convergence experiments (the paper's Figs. 8 and 9)",
        description="Run uniform allocation, Thompson sampling and Dex-Net 1.0 (correlated Thompson sampling with "
                    "priors from a grasp database) on held-out test objects and write the normalised P_F of the "
                    "returned grasp against iteration (curves.csv, curves.png) and the iterations each method "
                    "needs to reach 90 % and 95 % of the best grasp (iterations.csv).")
    p.add_argument("config", type=Path, help="TOML config, e.g. experiments/configs/paper_fig9.toml")
    p.add_argument("--out", type=Path, help="output folder (default results/converge/<config name>)")
    add_set_option(p, "n_trials=5")
    p.add_argument("--workers", type=positive_int, help="worker processes (default: the config's executor.workers)")
    add_output_options(p)
    p.set_defaults(func=cmd_converge)
