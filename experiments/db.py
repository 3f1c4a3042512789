"""`dexsim db build | info | neighbours`: build the prior-object database and look into it.

The pipeline is in experiments.db_build (imported when a command runs, so that
`dexsim` starts quickly); the file layout is in planning.database and docs/database.md.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from experiments.config import apply_overrides, load_toml


def _config(args):
    from experiments.db_build import build_config
    mapping = load_toml(args.config) if args.config else {}
    return build_config(apply_overrides(mapping, list(args.set)))


def cmd_build(args) -> int:
    from experiments.db_build import build_database
    from planning.database import DATABASE_FILE
    from planning.mesh import MeshError
    try:
        result = build_database(_config(args), args.out, args.workers, progress=not args.quiet)
    except MeshError as exc:
        print(f"dexsim: error: {exc}", file=sys.stderr)
        return 1
    r = result.report
    print(f"database: {result.folder / DATABASE_FILE}: {result.n_objects} objects, {len(result.failures)} failed")
    for p in result.failures:
        print(f"failed: {p.source}: {p.reason}")
    print(f"shape: 1-NN category accuracy of {r.n_held_out} held-out objects against {r.n_train} training "
          f"objects: psi (MV-CNN + PCA) {r.psi_accuracy:.1%}, D2 {r.d2_accuracy:.1%}; "
          f"training {r.seconds:.0f} s")
    print("seconds: " + ", ".join(f"{k} {v:.0f}" for k, v in result.seconds.items()))
    return 0


def _open(path):
    from planning.database import GraspDatabase
    try:
        return GraspDatabase.open(path)
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"dexsim: error: {exc}", file=sys.stderr)
        return None


def cmd_info(args) -> int:
    import collections
    db = _open(args.db)
    if db is None:
        return 2
    with db:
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
    return 0


def cmd_neighbours(args) -> int:
    db = _open(args.db)
    if db is None:
        return 2
    with db:
        try:
            rows = db.neighbours(args.name, args.n, among=db.names[:args.among_first] if args.among_first else None)
        except KeyError as exc:
            print(f"dexsim: error: {exc.args[0]}", file=sys.stderr)
            return 2
        print(f"{args.name} ({db.category(args.name)}):")
        for name, d in rows:
            print(f"  {name:20s} {db.category(name):14s} {d:.4g}")
    return 0


def register(subparsers) -> None:
    """Add `dexsim db build | info | neighbours`."""
    p = subparsers.add_parser("db", help="build and query the prior-object grasp database",
                              description="The Dex-Net prior-object database: corpus + random_urdfs objects "
                                          "with labelled grasps, features and MV-CNN shape descriptors.")
    sub = p.add_subparsers(dest="db_command", metavar="SUBCOMMAND", required=True)
    b = sub.add_parser("build", help="build, resume or grow a database (parallel, resumable)")
    b.add_argument("--out", type=Path, default=Path("results/db"), help="database folder (default results/db)")
    b.add_argument("--config", type=Path, help="TOML with [database], [objects] and held_out settings")
    b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key, e.g. --set objects.per_category=5 --set database.n_draws=50")
    b.add_argument("--workers", type=int, help="worker processes (default: all cores)")
    b.add_argument("--quiet", action="store_true", help="no progress bars")
    b.set_defaults(func=cmd_build)
    i = sub.add_parser("info", help="summarise a database")
    i.add_argument("db", type=Path, nargs="?", default=Path("results/db"), help="database folder or file")
    i.set_defaults(func=cmd_info)
    n = sub.add_parser("neighbours", help="nearest objects of a stored object in psi space")
    n.add_argument("db", type=Path, help="database folder or file")
    n.add_argument("name", help="object name, e.g. bottle_0003")
    n.add_argument("-n", type=int, default=10, help="how many (default 10)")
    n.add_argument("--among-first", type=int, help="search only the first N objects of the database")
    n.set_defaults(func=cmd_neighbours)
