"""The database commands (db build, info, neighbours) and the convergence experiments (converge)."""

from __future__ import annotations

import collections
import json
from pathlib import Path

from experiments.cli.common import (EXIT_FAILURES, EXIT_OK, EXIT_USAGE, add_output_options, add_set_option, error,
                                    positive_int, relative, reporter)
from experiments.run.config import apply_overrides, build, load_toml


def cmd_build(args) -> int:
    from experiments.studies.database import build_config, build_database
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
    from experiments.studies.converge import open_database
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
    from experiments.studies.converge import open_database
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
    from experiments.studies.converge import GROUPS, ConvergeConfig, method_label, run_converge
    overrides = list(args.set) + ([f"executor.workers={args.workers}"] if args.workers is not None else [])
    mapping = apply_overrides(load_toml(args.config), overrides)
    if args.objects:
        test = dict(mapping.get("test", {}))
        test["paths"] = [*test.get("paths", []), *(str(p) for p in args.objects)]
        mapping["test"] = test
    config = build(ConvergeConfig, mapping)
    out = args.out or Path("results") / "converge" / Path(args.config).stem
    result = run_converge(config, out, reporter(args), progress=not args.quiet)
    seeds = config.test.corpus_seeds
    shown = [*GROUPS, *(f"{g}, seed {s}" for s in seeds for g in GROUPS[:2] if len(seeds) > 1)]
    rows = [r for r in result.iterations if r["rule"] == "lcb" and r["group"] in shown]
    if rows:
        print(f"{'group':28s} {'method':50s} {'iter 1 [95% interval]':>22s} {'final [95% interval]':>22s} "
              f"{'to 90%':>7s} {'to 95%':>7s} {'x TS to 90%':>11s}")
        for r in sorted(rows, key=lambda r: (shown.index(r["group"]), config.methods.index(r["method"]))):
            print(f"{r['group']:28s} {method_label(r['method']):50s} "
                  f"{r['first']:7.3f} [{r['first_low']:.3f}, {r['first_high']:.3f}] "
                  f"{r['final']:7.3f} [{r['final_low']:.3f}, {r['final_high']:.3f}] "
                  f"{r['iterations_to_90']:7d} {r['iterations_to_95']:7d} {r.get('speedup_to_90', float('nan')):11.2f}")
    for method, t in result.targets.items():
        parts = []
        if "first_iteration" in t:
            lo, hi = t["first_iteration_interval"]
            parts.append(f"known categories: normalised P_F at iteration 1 {t['first_iteration']:.3f} "
                         f"[{lo:.3f}, {hi:.3f}] (target 0.90)")
        if "speedup_to_90" in t:
            lo, hi = t["speedup_to_90_interval"]
            parts.append(f"iterations to 90 % {t['speedup_to_90']:.2f}x fewer than Thompson sampling "
                         f"[{lo:.2f}, {hi:.2f}] (target 2x)")
        if "novel_margin_vs_thompson_low" in t:
            parts.append(f"novel categories: worst margin over Thompson sampling's lower bound from iteration "
                         f"{config.margin_from} on {t['novel_margin_vs_thompson_low']:+.3f} at iteration "
                         f"{t['novel_margin_worst_at']} (target >= 0)")
        print(f"target, {method_label(method)}: " + "; ".join(parts))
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
    p.add_argument("--objects", type=Path, nargs="+", metavar="PATH",
                   help="mesh files, folders or TOML manifests to add as test objects (test.paths)")
    add_set_option(p, "n_trials=5")
    p.add_argument("--workers", type=positive_int, help="worker processes (default: the config's executor.workers)")
    add_output_options(p)
    p.set_defaults(func=cmd_converge)
