"""`dexsim simulate` and `dexsim replay`: run labelled grasps in PyBullet and MuJoCo under the labels' own draws.

`dexsim simulate LABEL_DIR --engine both --draws M --out DIR` reads a label
folder (from `dexsim label`), rebuilds the label run's noise model and seed
from its manifest, and runs draws 0..M-1 of every grasp, so that trial
(object, grasp, draw) pairs with the analytic label of the same draw. Output
(docs/sim.md has every column):

    manifest.json        kind "simulate", the resolved sim config, the label folder and its config
    trials.parquet       one row per (object, grasp, draw, engine)
    objects.parquet      one row per (object, engine): status, collision assets, counts
    parts/<object>/<engine>/<first>-<last>.parquet   blocks of grasps; a rerun skips finished blocks
    videos/              with --videos N: replays of trials that disagree with the analytic closure

`dexsim replay LABEL_DIR --object O --grasp K --draw I --engine E --out FILE.mp4`
renders one trial off-screen.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from experiments.config import ConfigError, apply_overrides, build, load_toml, to_dict
from experiments.label import LabelConfig, grasps_from_table
from experiments.store import atomic_write_json, atomic_write_table, open_run
from planning.mesh import load_prepared
from planning.noise import Draws, draws_for_grasps, nominal_draws
from sim.assets import DEFAULT_CACHE_DIR, collision_assets
from sim.config import SimConfig
from sim.gripper import GripperError, check_width, load_gripper
from sim.session import ENGINES, TrialBatch, open_session
from sim.trial import OUTCOMES

EXIT_OK, EXIT_FAILURES, EXIT_USAGE = 0, 1, 2
# Grasps per stored block: the most work an interruption can lose.
BLOCK_GRASPS = 10
TWIST_NAMES = ("tx", "ty", "tz", "rx", "ry", "rz")


class LabelFolderError(ValueError):
    """A label folder that cannot be simulated; the message names the folder and the problem."""


def read_label_run(folder: Path) -> tuple[LabelConfig, pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """(label config, objects, grasps, draws) of a `dexsim label` folder. Raises LabelFolderError."""
    folder = Path(folder)
    manifest = folder / "manifest.json"
    if not manifest.is_file():
        raise LabelFolderError(f"{folder}: not a label folder (no manifest.json)")
    meta = json.loads(manifest.read_text())
    if meta.get("kind") != "label":
        raise LabelFolderError(f"{folder}: holds a {meta.get('kind')!r} run, not labels")
    try:
        config = build(LabelConfig, meta["config"])
    except ConfigError as exc:
        raise LabelFolderError(f"{manifest}: {exc}") from None
    tables = []
    for name in ("objects", "grasps", "draws"):
        path = folder / f"{name}.parquet"
        if not path.is_file():
            raise LabelFolderError(f"{folder}: no {name}.parquet (did `dexsim label` finish?)")
        tables.append(pq.read_table(path).to_pandas())
    return config, *tables


def sim_config_from(path: Path | None, overrides: list[str]) -> SimConfig:
    mapping = load_toml(path) if path else {}
    return build(SimConfig, apply_overrides(mapping, overrides))


def trial_rows(name: str, engine: str, protocol: str, grasp_ids: np.ndarray, draw_ids: np.ndarray,
               draws: Draws, batch: TrialBatch, labels: pd.DataFrame) -> pa.Table:
    """One row per (grasp, draw) of a block, with the draw's parameters and its analytic label."""
    k, m = batch.outcome.shape
    g = np.repeat(grasp_ids.astype(np.int64), m)
    d = np.tile(draw_ids.astype(np.int64), k)
    cols = {"object": [name] * (k * m), "grasp_id": g, "draw": d, "engine": [engine] * (k * m),
            "protocol": [protocol] * (k * m), "outcome": [OUTCOMES[c] for c in batch.outcome.reshape(-1)],
            "slip": batch.slip.reshape(-1), "slip_angle": batch.slip_angle.reshape(-1),
            "time_of_loss": batch.time_of_loss.reshape(-1), "phase": [str(p) for p in batch.phase.reshape(-1)],
            "closed_gap": batch.closed_gap.reshape(-1), "sim_time": batch.sim_time.reshape(-1),
            "friction": draws.friction.reshape(-1)}
    for i, n in enumerate(TWIST_NAMES):
        cols[f"object_{n}"] = draws.object_twist[..., i].reshape(-1)
    for i, n in enumerate(TWIST_NAMES):
        cols[f"gripper_{n}"] = draws.gripper_twist[..., i].reshape(-1)
    key = pd.MultiIndex.from_arrays([g, d])
    analytic = labels.reindex(key)
    cols["closure"] = pa.array(analytic["closure"].to_numpy(dtype=object), type=pa.bool_(), from_pandas=True)
    cols["analytic_contact"] = pa.array(analytic["contact"].to_numpy(dtype=object), type=pa.string(),
                                        from_pandas=True)
    return pa.table(cols)


def _block_path(out: Path, name: str, engine: str, first: int, last: int) -> Path:
    return out / "parts" / name / engine / f"{first:05d}-{last:05d}.parquet"


def simulate_run(label_dir: Path, out: Path, engines: list[str], n_draws: int, config: SimConfig,
                 cache_dir: Path = DEFAULT_CACHE_DIR, objects: list[str] | None = None,
                 progress: bool = True) -> tuple[pd.DataFrame, list[dict]]:
    """Simulate every labelled grasp (draws 0..n_draws-1) in each engine; resumable. Returns
    (trials table, per-(object, engine) rows). Raises LabelFolderError or GripperError for input that
    cannot be simulated at all; an object that fails becomes an error row and the run goes on."""
    if n_draws < 1:
        raise LabelFolderError(f"--draws must be at least 1, got {n_draws}")
    label_config, objs, grasps, draws_table = read_label_run(label_dir)
    spec = load_gripper(config.gripper)
    check_width(spec, label_config.prepare.gripper_width, f"the labels in {label_dir}")
    run_config = {"sim": to_dict(config), "engines": list(engines), "draws": int(n_draws),
                  "label_dir": str(Path(label_dir).resolve()), "label_config": to_dict(label_config),
                  "seed": label_config.seed}
    folder = open_run(out, "simulate", run_config)
    ok = objs[objs["status"] == "ok"]["object"].tolist()
    names = [n for n in ok if objects is None or n in objects]
    draw_ids = np.arange(n_draws)
    total = sum(int((grasps["object"] == n).sum()) for n in names) * n_draws * len(engines)
    bar = tqdm(total=total, desc="simulate", unit="trial", disable=not progress, smoothing=0.05)
    rows: list[dict] = []
    for name in names:
        g_rows = grasps[grasps["object"] == name].sort_values("grasp_id")
        grasp_ids = g_rows["grasp_id"].to_numpy()
        labels = draws_table[draws_table["object"] == name].set_index(["grasp_id", "draw"])
        for engine in engines:
            row = {"object": name, "engine": engine, "status": "ok", "reason": ""}
            blocks = [(s, min(s + BLOCK_GRASPS, len(grasp_ids))) for s in range(0, len(grasp_ids), BLOCK_GRASPS)]
            todo = [b for b in blocks if not _block_path(folder, name, engine, grasp_ids[b[0]],
                                                         grasp_ids[b[1] - 1]).exists()]
            bar.update(sum(last - first for first, last in blocks if (first, last) not in todo) * n_draws)
            try:
                obj = load_prepared(Path(label_dir) / "objects" / name / "prepared")
                start = time.perf_counter()
                assets = collision_assets(obj, cache_dir, config.decomposition)
                row |= {"assets_method": assets.method, "assets_fell_back": assets.fell_back,
                        "assets_reason": assets.reason, "assets_pieces": len(assets.pieces),
                        "assets_seconds": assets.seconds, "assets_cached": assets.cached,
                        "assets_wall_seconds": time.perf_counter() - start}
                if todo:
                    gs = grasps_from_table(g_rows)
                    with open_session(engine, obj, assets, config,
                                      friction_mean=label_config.noise.friction_mean) as session:
                        for first, last in todo:
                            ids = grasp_ids[first:last]
                            draws = draws_for_grasps(label_config.noise, label_config.seed, name, ids, draw_ids)
                            batch = session.run_draws(gs.take(np.arange(first, last)), draws,
                                                      progress=bar.update)
                            atomic_write_table(_block_path(folder, name, engine, ids[0], ids[-1]),
                                               trial_rows(name, engine, config.protocol, ids, draw_ids, draws,
                                                          batch, labels))
            except (OSError, ValueError, KeyError, RuntimeError) as exc:
                row |= {"status": "error", "reason": f"{type(exc).__name__}: {exc}".splitlines()[0]}
            rows.append(row)
    bar.close()
    trials = _merge(folder, rows)
    return trials, rows


def _merge(folder: Path, rows: list[dict]) -> pd.DataFrame:
    parts = sorted((folder / "parts").glob("*/*/*.parquet")) if (folder / "parts").exists() else []
    table = pa.concat_tables([pq.read_table(p) for p in parts]) if parts else None
    if table is not None:
        table = table.sort_by([("object", "ascending"), ("engine", "ascending"), ("grasp_id", "ascending"),
                               ("draw", "ascending")])
        atomic_write_table(folder / "trials.parquet", table.combine_chunks())
    summary = pd.DataFrame(rows)
    trials = table.to_pandas() if table is not None else pd.DataFrame()
    if len(trials) and len(summary):
        counts = trials.groupby(["object", "engine"])["outcome"].value_counts().unstack(fill_value=0)
        summary = summary.merge(counts.reset_index(), on=["object", "engine"], how="left")
    if len(summary):
        atomic_write_table(folder / "objects.parquet", pa.Table.from_pandas(summary, preserve_index=False))
    return trials


def _engines(choice: str) -> list[str]:
    return list(ENGINES) if choice == "both" else [choice]


def _error(message: str) -> None:
    print(f"dexsim: error: {message}", file=sys.stderr)


def cmd_simulate(args) -> int:
    try:
        config = sim_config_from(args.config, list(args.set))
        trials, rows = simulate_run(args.label_dir, args.out, _engines(args.engine), args.draws, config,
                                    args.cache, args.objects, progress=not args.quiet)
    except (LabelFolderError, GripperError) as exc:
        _error(str(exc))
        return EXIT_USAGE
    failures = [r for r in rows if r["status"] != "ok"]
    for r in failures:
        _error(f"{r['object']} ({r['engine']}): {r['reason']}")
    if len(trials):
        table = trials.groupby(["engine", "outcome"]).size().unstack(fill_value=0)
        print(table.to_string())
        if trials["closure"].notna().any():
            paired = trials.dropna(subset=["closure"])
            agree = (paired["closure"].astype(bool) == (paired["outcome"] == "held")).groupby(paired["engine"]).mean()
            print("agreement of held with analytic closure, per engine: "
                  + ", ".join(f"{e} {v:.3f}" for e, v in agree.items()))
    print(f"trials written to {Path(args.out) / 'trials.parquet'}")
    if args.videos and len(trials):
        for path in film_disagreements(args.label_dir, args.out, trials, args.videos, config, args.cache):
            print(f"video: {path}")
    return EXIT_FAILURES if failures else EXIT_OK


def film_disagreements(label_dir: Path, out: Path, trials: pd.DataFrame, count: int, config: SimConfig,
                       cache_dir: Path = DEFAULT_CACHE_DIR) -> list[Path]:
    """Replay videos of up to ``count`` trials whose outcome disagrees with the analytic closure of the
    same draw (held without closure, or closure but not held), in table order, into out/videos/."""
    paired = trials.dropna(subset=["closure"])
    odd = paired[paired["closure"].astype(bool) != (paired["outcome"] == "held")].head(count)
    paths = []
    for row in odd.itertuples():
        path = Path(out) / "videos" / f"{row.object}_g{row.grasp_id}_d{row.draw}_{row.engine}.mp4"
        if not path.exists():
            replay(label_dir, row.object, int(row.grasp_id), int(row.draw), row.engine, path, config, cache_dir)
        paths.append(path)
    return paths


def replay(label_dir: Path, name: str, grasp_id: int, draw: int | None, engine: str, out: Path,
           config: SimConfig, cache_dir: Path = DEFAULT_CACHE_DIR) -> tuple[object, int]:
    """Render one trial to an mp4 (draw None: the nominal pose and the mean friction). Returns (outcome, frames)."""
    from sim.video import record_trial
    label_config, objs, grasps, _ = read_label_run(label_dir)
    check_width(load_gripper(config.gripper), label_config.prepare.gripper_width, f"the labels in {label_dir}")
    if name not in set(objs.loc[objs["status"] == "ok", "object"]):
        raise LabelFolderError(f"{label_dir}: no labelled object {name!r} "
                               f"(have: {', '.join(objs.loc[objs['status'] == 'ok', 'object'])})")
    rows = grasps[grasps["object"] == name].sort_values("grasp_id")
    where = np.flatnonzero(rows["grasp_id"].to_numpy() == grasp_id)
    if not len(where):
        raise LabelFolderError(f"{label_dir}: object {name!r} has no grasp {grasp_id} (0..{len(rows) - 1})")
    grasp = grasps_from_table(rows)[int(where[0])]
    if draw is None:
        d = nominal_draws(label_config.noise, (1, 1))
    else:
        d = draws_for_grasps(label_config.noise, label_config.seed, name, [grasp_id], [draw])
    obj = load_prepared(Path(label_dir) / "objects" / name / "prepared")
    assets = collision_assets(obj, cache_dir, config.decomposition)
    with open_session(engine, obj, assets, config, visual=True,
                      friction_mean=label_config.noise.friction_mean) as session:
        return record_trial(session, grasp, d.object_pose[0, 0], d.gripper_offset[0, 0], d.friction[0, 0], out)


def cmd_replay(args) -> int:
    try:
        config = sim_config_from(args.config, list(args.set))
        outcome, frames = replay(args.label_dir, args.object, args.grasp, args.draw, args.engine, args.out,
                                 config, args.cache)
    except (LabelFolderError, GripperError) as exc:
        _error(str(exc))
        return EXIT_USAGE
    print(f"{args.object} grasp {args.grasp} draw {args.draw} in {args.engine}: {outcome.outcome} "
          f"(slip {outcome.slip * 1e3:.1f} mm, phase {outcome.phase}); {frames} frames written to {args.out}")
    return EXIT_OK


# Objects the demo films, in order of preference; the first labelled ones stand in.
DEMO_OBJECTS = ("mug", "bunny")


def simulate_demo(label_folder: Path, out_folder: Path, n_objects: int = 2,
                  cache_dir: Path = DEFAULT_CACHE_DIR) -> list[Path]:
    """Film the best and the worst grasp (by P_F) of a few demo objects in both engines (lift protocol,
    nominal pose, mean friction); returns the mp4 paths. Writes demo.json with each video's outcome."""
    _, objs, grasps, _ = read_label_run(label_folder)
    ok = objs.loc[objs["status"] == "ok", "object"].tolist()
    names = [n for n in DEMO_OBJECTS if n in ok] + [n for n in ok if n not in DEMO_OBJECTS]
    config = SimConfig(protocol="lift")
    out_folder = Path(out_folder)
    paths, summary = [], []
    for name in names[:n_objects]:
        rows = grasps[grasps["object"] == name]
        picks = {"best": int(rows.loc[rows["pf"].idxmax(), "grasp_id"]),
                 "worst": int(rows.loc[rows["pf"].idxmin(), "grasp_id"])}
        for label, grasp_id in picks.items():
            for engine in ENGINES:
                path = out_folder / f"{name}_{label}_g{grasp_id}_{engine}.mp4"
                outcome, frames = replay(label_folder, name, grasp_id, None, engine, path, config, cache_dir)
                pf = float(rows.loc[rows["grasp_id"] == grasp_id, "pf"].iloc[0])
                summary.append({"object": name, "which": label, "grasp_id": grasp_id, "pf": pf, "engine": engine,
                                "outcome": outcome.outcome, "frames": frames, "video": path.name})
                paths.append(path)
    atomic_write_json(out_folder / "demo.json", summary)
    return paths


def register(subparsers) -> None:
    """Add `simulate` and `replay` to the dexsim command line."""
    p = subparsers.add_parser("simulate", help="run labelled grasps in PyBullet and/or MuJoCo",
                              description="Simulate every labelled grasp under the labels' own draws "
                                          "(0..M-1) and write one row per trial to DIR/trials.parquet.")
    p.add_argument("label_dir", type=Path, help="a folder written by `dexsim label`")
    p.add_argument("--engine", choices=[*ENGINES, "both"], default="both")
    p.add_argument("--draws", type=int, default=10, help="draws per grasp (default 10)")
    p.add_argument("--out", type=Path, default=Path("results/simulate"), help="output folder")
    p.add_argument("--objects", nargs="+", help="only these labelled objects")
    p.add_argument("--videos", type=int, default=0, metavar="N",
                   help="also film N trials whose outcome disagrees with the analytic closure (DIR/videos/)")
    _add_sim_options(p)
    p.set_defaults(func=cmd_simulate)

    p = subparsers.add_parser("replay", help="render one simulated trial to an mp4",
                              description="Run one (object, grasp, draw) trial with an off-screen camera.")
    p.add_argument("label_dir", type=Path, help="a folder written by `dexsim label`")
    p.add_argument("--object", required=True)
    p.add_argument("--grasp", type=int, required=True)
    p.add_argument("--draw", type=int, help="draw index (default: the nominal pose and the mean friction)")
    p.add_argument("--engine", choices=list(ENGINES), default="mujoco")
    p.add_argument("--out", type=Path, required=True, help="the mp4 to write")
    _add_sim_options(p)
    p.set_defaults(func=cmd_replay)


def _add_sim_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="TOML with simulation settings (sim.config.SimConfig)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting, e.g. --set protocol=shake --set mujoco.condim=6 (repeatable)")
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE_DIR, help="collision-asset cache folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
