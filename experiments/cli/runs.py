"""The run commands: label, simulate, sweep, report, replay, demo, objects."""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

from experiments.cli.common import (EXIT_FAILURES, EXIT_OK, EXIT_USAGE, add_executor_options, add_output_options,
                                    add_set_option, error, executor_config, non_negative_int, positive_float,
                                    positive_int, relative, reporter)
from experiments.pipeline.simulate import DEFAULT_CACHE_DIR
from experiments.run.config import apply_overrides, build, load_toml
from experiments.run.objects import BUNDLED_MANIFEST, load_manifest, sources_from_paths
from planning.files.meshes import GEOMETRY_KINDS
from planning.grasp_io import FORMATS, FRAMES, WIDTH_POLICIES, WIDTH_TOLERANCE
from planning.planner import PLAN_POLICIES
from planning.units import UNIT_CHOICES
from sim.gripper_profiles import DEFAULT_GRIPPER, available_grippers
from sim.session import ENGINES


def _print_failures(result) -> None:
    for f in result.object_failures:
        error(f"{f.source}: {f.reason}")
    for f in result.task_failures:
        what = " ".join(str(f.labels[k]) for k in ("object", "engine", "variant", "protocol") if f.labels.get(k))
        error(f"{f.stage} of {what or f.task} failed after {f.attempts} attempts: {f.error}")


def _exit_code(result) -> int:
    return EXIT_OK if result.ok else EXIT_FAILURES


# -- label --------------------------------------------------------------------------------------------

def _label_config(args):
    from experiments.pipeline.label import resolve_label_config
    mapping = load_toml(args.config) if args.config else {}
    explicit = []
    if args.grasps is not None:
        explicit.append(f"sampler.n_grasps={args.grasps}")
    if args.draws is not None:
        explicit.append(f"n_draws={args.draws}")
    if args.seed is not None:
        explicit.append(f"seed={args.seed}")
    if args.gripper is not None:
        explicit.append(f"gripper={args.gripper!r}")
    if args.rescale:
        explicit.append("prepare.rescale=true")
    return resolve_label_config(apply_overrides(mapping, explicit + list(args.set)))


def _print_label_summary(folder: Path) -> int:
    """The labelled objects' table and notes, and where each mass comes from; returns how many."""
    from experiments.run import schema
    objects = schema.read(folder, schema.OBJECTS, required=False)
    ok = objects[objects.status == "ok"].copy()
    if len(ok):
        ok["size_mm"] = [f"{r.extent_x * 1e3:.0f}x{r.extent_y * 1e3:.0f}x{r.extent_z * 1e3:.0f}"
                         for r in ok.itertuples()]
        ok["mass_g"] = ok["mass"] * 1e3
        ok["units"] = ok["units"] + " (" + ok["units_how"] + ")"
        # Rows labelled before densities were recorded had the default one.
        ok["mass_from"] = ok["mass_from"].fillna("default")
        ok["kg/m3"] = ok["density"].fillna(ok["mass"] / ok["volume"]).round().astype(int)
        cols = ["object", "units", "size_mm", "faces", "watertight", "mass_g", "kg/m3", "n_grasps", "pf_mean",
                "pf_max"]
        print(ok[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}"))
        for r in ok.itertuples():
            if r.notes:
                print(f"note: {r.object}: {r.notes}")
        default = ok[ok.mass_from == "default"]
        if len(default):
            densities = sorted(set(default["kg/m3"].round(6)))
            print(f"note: mass of {', '.join(default.object)}: a uniform solid of "
                  f"{' / '.join(f'{d:g}' for d in densities)} kg/m^3 (the default, prepare.density); give an "
                  "object's density or mass with --density / --mass or in a manifest (density = ..., mass = ...)")
    return len(ok)


def cmd_label(args) -> int:
    from experiments.pipeline.chain import execute
    if not args.meshes and not args.manifest:
        error(f"give mesh files or folders, or --manifest FILE (the bundled one is {BUNDLED_MANIFEST})")
        return EXIT_USAGE
    config = _label_config(args)
    sources = load_manifest(args.manifest) if args.manifest else []
    sources += _mesh_sources(args, args.meshes)
    result = execute(args.out, config, sources, executor=executor_config(args), reporter=reporter(args),
                     redo_changed=args.redo_changed)
    _print_failures(result)
    labelled = _print_label_summary(result.folder)
    if labelled:
        print(f"labels of {labelled} object{'s' if labelled > 1 else ''} in {relative(result.folder)}")
    return _exit_code(result)


def _mesh_sources(args, paths) -> list:
    """The objects of the mesh arguments, read with the command's scale, unit, geometry, density, mass."""
    return sources_from_paths(paths, scale=args.scale, units=args.units or "",
                              geometry=getattr(args, "geometry", None) or "", density=args.density or 0.0,
                              mass=args.mass or 0.0)


# -- simulate -------------------------------------------------------------------------------------------

def _sim_settings(args, label_keys: bool = False) -> tuple[dict, dict]:
    """The simulation settings of --config and --set; with label_keys, ``label.*`` keys (a label table of
    --config, --set label.KEY=VALUE) make a second mapping, the label's."""
    mapping = apply_overrides(load_toml(args.config) if args.config else {}, list(args.set))
    label = mapping.pop("label", {}) if label_keys else {}
    return mapping, label


def cmd_simulate(args) -> int:
    from experiments.pipeline.chain import execute, simulate_run
    from experiments.pipeline.inputs import check_grasp_widths
    from experiments.pipeline.pinned import label_of_run
    from experiments.pipeline.selection import SelectionConfig
    from experiments.pipeline.simulate import SimulationConfig
    from sim.config import SimConfig
    from sim.session import ENGINES
    settings, label_mapping = _sim_settings(args, label_keys=bool(args.grasps))
    if args.grasps:
        # Another planner's (or a robot's) grasps on a mesh: label them (the same draws and predictors as
        # dexsim's own candidates, --set label.KEY=VALUE as any run), then simulate every one of them.
        from experiments.pipeline.label import resolve_label_config
        if args.out is None:
            error("--grasps FILE needs --out RUN (the run folder to write)")
            return EXIT_USAGE
        sources = _mesh_sources(args, [args.run])
        if len(sources) != 1:
            error(f"--grasps FILE goes with one mesh file, got {len(sources)} objects from {args.run}")
            return EXIT_USAGE
        sources = [dataclasses.replace(sources[0], grasps=str(args.grasps))]
        settings.setdefault("gripper", args.gripper or DEFAULT_GRIPPER)
        label_mapping = {"grasp_frame": args.grasp_frame or "", "grasp_width_policy": args.width_policy,
                         "n_draws": max(100, args.draws)} | label_mapping
        label = resolve_label_config(label_mapping | {"gripper": settings["gripper"]}, "label.").for_simulation(
            build(SimConfig, settings))
        note = check_grasp_widths(args.grasps, label)
        if note:
            print(f"note: {note}")
    else:
        label, sources = label_of_run(args.run)
        if args.gripper is not None and args.gripper != label.gripper:
            error(f"{args.run} was labelled for gripper {label.gripper!r}, not {args.gripper!r}; label the "
                  "objects again for that gripper (dexsim label --gripper ...)")
            return EXIT_USAGE
    settings.setdefault("gripper", label.gripper)
    protocol = build(SimConfig, settings).protocol
    simulation = build(SimulationConfig, {
        "engines": list(ENGINES) if args.engine == "both" else [args.engine], "protocols": [protocol],
        "draws": args.draws, "settings": settings, "cache_dir": str(args.cache)})
    selection = (SelectionConfig(mode=args.selection, grasps_per_object=args.per_object)
                 if args.selection else None)
    only = set(args.objects) if args.objects else None
    if args.grasps:
        result = execute(args.out, label, sources, selection or SelectionConfig(mode="all"), simulation,
                         executor_config(args), reporter(args), redo_changed=args.redo_changed)
    else:
        result = simulate_run(args.run, simulation, selection, args.out, only, executor_config(args), reporter(args),
                              redo_changed=args.redo_changed)
    _print_failures(result)
    trials = _print_trial_summary(result.folder)
    if args.videos and trials:
        from experiments.report.videos import surprising_videos
        for caption, path in surprising_videos(result.folder, args.videos, args.cache):
            print(f"video: {relative(path)} ({caption})")
    if trials:
        print(f"{trials} trials in {relative(result.folder / 'trials.parquet')}")
        _print_real_agreement(result.folder)
    return _exit_code(result)


def _print_real_agreement(folder: Path) -> None:
    """For grasps with real robot outcomes: each engine's and each predictor's agreement with them, and the
    report (whose first section is the same table)."""
    from experiments.report.analysis import analyse, load_tables
    from experiments.report.build import report_run
    analysis = analyse(load_tables(folder), reps=1000)
    if analysis.real.empty:
        return
    real = analysis.real
    print(f"against {int(real.real_trials.iloc[0])} real trials of {int(real.grasps.iloc[0])} grasps "
          f"(real success {real.real_success.iloc[0]:.2f}; [95 % interval over the real grasps]):")
    for r in real.itertuples():
        def fmt(v, lo, hi):
            return "n/a" if math.isnan(v) else f"{v:.2f}" + (f" [{lo:.2f}, {hi:.2f}]" if not math.isnan(lo) else "")
        print(f"  {r.judge:45s} accuracy {fmt(r.accuracy, r.accuracy_low, r.accuracy_high):20s} "
              f"ROC-AUC {fmt(r.auc, r.auc_low, r.auc_high)}")
    print(f"report: {relative(report_run(folder))}")


def cmd_plan(args) -> int:
    from experiments.pipeline.chain import execute
    from experiments.pipeline.label import LabelConfig
    from experiments.pipeline.plan import PlannerConfig, label_for_database
    from experiments.pipeline.selection import SelectionConfig
    from experiments.run import schema
    planner = PlannerConfig(database=str(args.db), policy=args.policy, n_iterations=args.iterations,
                            budgets=tuple(b for b in args.budgets if b <= args.iterations),
                            n_neighbours=args.neighbours, top=args.top)
    label = label_for_database(args.db, LabelConfig().for_gripper(args.gripper or DEFAULT_GRIPPER))
    sources = _mesh_sources(args, args.meshes)
    result = execute(args.out, label, sources, SelectionConfig(mode="plan", grasps_per_object=args.top),
                     executor=executor_config(args), reporter=reporter(args), planner=planner,
                     redo_changed=args.redo_changed)
    _print_failures(result)
    plan = schema.read(result.folder, schema.PLAN, required=False)
    grasps = schema.read(result.folder, schema.GRASPS, required=False)
    neighbours = schema.read(result.folder, schema.NEIGHBOURS, required=False)
    for name, rows in plan.groupby("object", sort=True):
        top = rows.sort_values("rank").head(min(5, args.top)).merge(grasps[["object", "grasp_id", "pf"]])
        near = neighbours[neighbours.object == name].sort_values("rank")
        print(f"{name}: {args.policy}, {args.iterations} iterations; prior objects: "
              + (", ".join(f"{n.neighbour} ({n.category})" for n in near.head(5).itertuples()) or "none"))
        print(top[["rank", "grasp_id", "mean", "lcb", "pulls", "pf"]].rename(
            columns={"mean": "posterior mean", "lcb": "lower bound", "pf": "label P_F"}).to_string(
            index=False, float_format=lambda v: f"{v:.3f}"))
    if len(plan):
        print(f"plan of {plan.object.nunique()} object(s) in {relative(result.folder)}; simulate its top {args.top} "
              f"grasps with `dexsim simulate {relative(result.folder)}`")
    return _exit_code(result)


def cmd_export(args) -> int:
    from experiments.report.export import export_run
    written = export_run(args.run, args.out, args.format, args.frame, args.objects, args.selected)
    for path in written:
        print(f"grasps written to {relative(path)}")
    if not written:
        error(f"{args.run}: no grasps to export (with --selected: none was selected)")
        return EXIT_FAILURES
    return EXIT_OK


def _print_trial_summary(folder: Path) -> int:
    """Outcomes per engine and the agreement of held with analytic closure; returns the trials."""
    from experiments.run import schema
    trials = schema.read(folder, schema.TRIALS, required=False)
    if trials.empty:
        return 0
    print(trials.groupby(["engine", "outcome"]).size().unstack(fill_value=0).to_string())
    touched = trials.outcome.isin(["held", "dropped"]).groupby(trials.engine).sum()
    agree = (trials.closure.astype(bool) == trials.held).groupby(trials.engine).mean()
    print("agreement of held with analytic closure, per engine: "
          + ", ".join(f"{e} {v:.3f}" + (" (no trial held or dropped: nothing to agree on)" if not touched[e] else "")
                      for e, v in agree.items()))
    return len(trials)


# -- sweep, demo, report ----------------------------------------------------------------------------------

def _sweep(config_path: Path | None, overrides: list[str], out: Path | None, args, best_and_worst: bool):
    from experiments.pipeline.sweep import load_sweep_config, resolve_sources, run_sweep
    from experiments.report.build import report_run
    config, base = load_sweep_config(config_path, overrides)
    sources = resolve_sources(config.objects, base)
    out = out or Path("results") / (Path(config_path).stem if config_path else "sweep")
    result = run_sweep(config, sources, out, reporter(args), redo_changed=getattr(args, "redo_changed", False))
    _print_failures(result)
    page = None
    if (result.folder / "trials.parquet").exists():
        page = report_run(result.folder, config.report.bootstrap, config.report.videos, best_and_worst,
                          config.simulation.cache_dir, config.report.object_videos)
    return result, page


def cmd_sweep(args) -> int:
    result, page = _sweep(args.config, args.set, args.out, args, best_and_worst=False)
    if page is None:
        print(f"no trials were simulated; see {relative(result.folder)}")
    else:
        _print_headline(page)
        print(f"report: {relative(page)}")
    return _exit_code(result)


def _print_headline(page: Path) -> None:
    """The report's conclusion and its main-condition numbers, as the page states them."""
    import pandas as pd
    decomp = pd.read_csv(page.parent / "decomposition.csv")
    main = decomp[(decomp.noise == "full") & (decomp.variant == "default")]
    if len(main):
        table = main.pivot_table(index="predictor_label", columns="engine", values="auc", sort=False)
        print("ROC-AUC for a simulated hold, main conditions:")
        print(table.to_string(float_format=lambda v: f"{v:.3f}"))
    print((page.parent / "conclusion.txt").read_text().strip())


def cmd_demo(args) -> int:
    """The main job on the bundled objects: a small database (built once), a sweep in both engines with
    the planners' picks, videos, the report."""
    from experiments.pipeline.sweep import CONFIG_DIR, DEMO_CONFIG, load_sweep_config
    from experiments.studies.database import build_config, build_database
    config, _ = load_sweep_config(DEMO_CONFIG, [])
    built = build_database(build_config(load_toml(CONFIG_DIR / "demo_db.toml")), config.plan.database,
                           reporter(args), progress=not args.quiet)
    if built.report is None:
        error(f"the demo database could not be built in {relative(built.folder)}")
        return EXIT_FAILURES
    print(f"prior-object database: {relative(built.folder)} ({built.n_objects} objects)")
    result, page = _sweep(DEMO_CONFIG, [], args.out, args, best_and_worst=True)
    if page is None:
        error("the demo simulated no trials")
        return EXIT_FAILURES
    _print_headline(page)
    print(f"report: {relative(page)}")
    return _exit_code(result)


def cmd_report(args) -> int:
    from experiments.report.build import report_run
    page = report_run(args.run, bootstrap=args.bootstrap, videos=args.videos, cache_dir=args.cache)
    print(f"report: {relative(page)}")
    return EXIT_OK


# -- replay, objects -------------------------------------------------------------------------------------

def cmd_replay(args) -> int:
    from experiments.report.videos import object_replay, replay
    from sim.config import SimConfig
    if args.out.suffix.lower() != ".mp4":
        if args.out.suffix or args.out.is_dir():
            error(f"{args.out}: replay writes an mp4 video; give --out a file name ending in .mp4")
            return EXIT_USAGE
        args.out = args.out.with_suffix(".mp4")
    settings = build(SimConfig, _sim_settings(args)[0]) if (args.config or args.set) else None
    if args.grasp is None:
        draw = 0 if args.draw is None else args.draw
        r = object_replay(args.run, args.object, args.out, args.cache, draw,
                          {e: settings for e in ("pybullet", "mujoco")} if settings else None)
        print(f"{r.caption}; {r.frames} frames written to {relative(r.path)}")
        return EXIT_OK
    r = replay(args.run, args.object, args.grasp, args.draw, args.engine, args.out, settings, args.cache)
    draw = f"draw {args.draw}" if args.draw is not None else "the nominal pose and mean friction"
    print(f"{args.object} grasp {args.grasp}, {draw}, in {args.engine}: {r.outcome} "
          f"(slip {r.slip * 1e3:.1f} mm, ended in {r.phase}); {r.frames} frames written to {relative(r.path)}")
    return EXIT_OK


def cmd_objects(args) -> int:
    for s in load_manifest(args.manifest):
        print(f"{s.name:14s} {s.category:10s} scale {s.scale:<6g} {s.path}")
    return EXIT_OK


# -- parsers: one function per command, the options two commands share declared once -----------------

def _add_sim_options(p: argparse.ArgumentParser) -> None:
    """The simulator's settings and the collision-asset cache (simulate, replay)."""
    p.add_argument("--config", type=Path, help="TOML with simulation settings (sim.config.SimConfig)")
    add_set_option(p, "protocol=shake --set mujoco.condim=6")
    p.add_argument("--cache", type=Path, default=Path(DEFAULT_CACHE_DIR),
                   help=f"collision-asset cache folder (default {DEFAULT_CACHE_DIR})")


def _add_mesh_options(p: argparse.ArgumentParser, which: str, geometry: bool = True) -> None:
    """How the mesh arguments are read: their scale, unit and (robot files) geometry."""
    p.add_argument("--scale", type=positive_float, default=1.0,
                   help=f"multiply {which}'s coordinates by this first (default 1)")
    p.add_argument("--units", choices=UNIT_CHOICES,
                   help=f"the unit of {which}'s coordinates (default auto: detected from the size, converted only "
                        "when unambiguous, refused otherwise)")
    if geometry:
        p.add_argument("--geometry", choices=GEOMETRY_KINDS,
                       help="robot files: visual (default) or collision geometry")
    weight = p.add_mutually_exclusive_group()
    weight.add_argument("--density", type=positive_float, metavar="KG_PER_M3",
                        help=f"the density of {which} (default: what the file says, an MJCF density or a URDF or MJCF "
                             "mass, else 1000: a uniform solid)")
    weight.add_argument("--mass", type=positive_float, metavar="KG", help=f"the mass of {which} (kg)")


def _add_redo_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--redo-changed", action="store_true",
                   help="objects whose file, grasps file or settings changed since they were labelled into the "
                        "folder: label them again and redo what was made from them (default: refuse, naming the file)")


def _gripper_help(what: str) -> str:
    return (f"{what} (assets/grippers: {', '.join(available_grippers())}; default {DEFAULT_GRIPPER}; or a TOML "
            "or URDF path): its opening and its body's boxes")


def _register_label(sub) -> None:
    p = sub.add_parser("label", help="sample antipodal grasps on meshes and label P_F and epsilon",
                       description="Prepare each mesh (clean, principal frame, SDF), sample antipodal candidates "
                                   "and label their probability of force closure under pose and friction noise. "
                                   "Writes a run folder (docs/formats.md) that `dexsim simulate` can extend.")
    p.add_argument("meshes", nargs="*", help="mesh files (OBJ, STL, PLY, OFF), glTF scenes (GLB, GLTF), robot "
                                             "files (URDF, MJCF), folders or TOML manifests of them")
    p.add_argument("--manifest", type=Path, help=f"TOML list of objects (bundled: {BUNDLED_MANIFEST})")
    _add_mesh_options(p, "the MESH arguments")
    p.add_argument("--rescale", action="store_true",
                   help="shrink objects whose smallest side exceeds 80 %% of the gripper's opening to fit it (the "
                        "paper's database practice; objects otherwise keep their true size)")
    p.add_argument("--out", type=Path, default=Path("results/label"), help="run folder (default results/label)")
    p.add_argument("--grasps", type=positive_int, help="antipodal candidates per object (default 250)")
    p.add_argument("--draws", type=positive_int, help="Monte Carlo draws per grasp for P_F (default 100)")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument("--gripper", help=_gripper_help("plan for this gripper profile"))
    p.add_argument("--config", type=Path,
                   help="TOML file with label settings (experiments.pipeline.label.LabelConfig)")
    add_set_option(p, "noise.object_rotation=0.2")
    _add_redo_option(p)
    add_executor_options(p)
    add_output_options(p)
    p.set_defaults(func=cmd_label)


def _register_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="run a run's labelled grasps (or another planner's) in PyBullet and MuJoCo",
                       description="Simulate the labelled grasps of a run folder under their own label draws "
                                   "(0..M-1) and add the trials to it (or to a new folder with --out). With "
                                   "--grasps FILE, RUN is a mesh file instead: its grasps from FILE (any planner's; "
                                   "docs/formats.md) are labelled like dexsim's own and simulated into --out.")
    p.add_argument("run", type=Path, help="a run folder written by `dexsim label` (or plan, sweep); with --grasps, "
                                          "the mesh file the grasps are for")
    p.add_argument("--grasps", type=Path, metavar="FILE",
                   help="grasps to evaluate (CSV, NPZ, JSON or ACRONYM HDF5; poses in the mesh file's frame)")
    p.add_argument("--grasp-frame", choices=tuple(FRAMES),
                   help="the grasps' gripper frame (default: the file's own, else its format's: franka_hand for HDF5)")
    p.add_argument("--width-policy", choices=WIDTH_POLICIES, default=WIDTH_POLICIES[0],
                   help=f"grasps whose width is not the gripper's opening (within {WIDTH_TOLERANCE * 1e3:g} mm): "
                        "refuse (exact, the default: name the gripper profiles whose opening fits) or evaluate them "
                        "from the full opening (opening)")
    p.add_argument("--gripper", help=_gripper_help("with --grasps: the gripper to evaluate them with (ACRONYM's "
                                                   "Franka grasps: franka_panda_urdf); else the one RUN was labelled "
                                                   "for"))
    _add_mesh_options(p, "the mesh (with --grasps)", geometry=False)
    p.add_argument("--engine", choices=[*ENGINES, "both"], default="both")
    p.add_argument("--draws", type=positive_int, default=10, help="draws per grasp (default 10)")
    p.add_argument("--out", type=Path, help="write into this new run folder instead of extending RUN")
    p.add_argument("--objects", nargs="+", metavar="NAME", help="only these labelled objects")
    p.add_argument("--selection", choices=("all", "stratified"),
                   help="which grasps: every candidate (default) or a sample stratified over P_F")
    p.add_argument("--per-object", type=positive_int, default=50,
                   help="grasps per object for --selection stratified (default 50)")
    p.add_argument("--videos", type=non_negative_int, default=0, metavar="N",
                   help="also film the N most surprising trials (RUN/report/videos/)")
    _add_sim_options(p)
    _add_redo_option(p)
    add_executor_options(p)
    add_output_options(p)
    p.set_defaults(func=cmd_simulate)


def _register_plan(sub) -> None:
    p = sub.add_parser("plan", help="plan grasps for meshes with the prior-object database (Dex-Net 1.0)",
                       description="Prepare each mesh at its true size, sample candidates as the database's objects "
                                   "were, find the nearest prior objects by shape, build the CCBP priors, run the "
                                   "planner (default Dex-Net 1.0: correlated Thompson sampling) for a budget of "
                                   "iterations, and write the ranked grasps with their posterior, lower confidence "
                                   "bound and the neighbours used into a run folder that `dexsim simulate` and "
                                   "`dexsim replay` take.")
    p.add_argument("meshes", nargs="+", help="mesh, glTF or robot files, folders or manifests of them")
    p.add_argument("--db", type=Path, required=True, help="the database folder or file (`dexsim db build`)")
    p.add_argument("--out", type=Path, default=Path("results/plan"), help="run folder (default results/plan)")
    p.add_argument("--policy", choices=PLAN_POLICIES, default="dexnet",
                   help="the planner (default dexnet: correlated Thompson sampling with priors)")
    p.add_argument("--iterations", type=positive_int, default=1000, help="force-closure evaluations (default 1000)")
    p.add_argument("--budgets", type=non_negative_int, nargs="+", default=[1, 10, 100, 1000],
                   help="also record the grasp returned after these many iterations")
    p.add_argument("--top", type=positive_int, default=10, help="grasps to rank and simulate (default 10)")
    p.add_argument("--neighbours", type=positive_int, default=10, help="prior objects (default 10)")
    p.add_argument("--gripper", help="the gripper (its opening must be the database's)")
    _add_mesh_options(p, "the meshes", geometry=False)
    _add_redo_option(p)
    add_executor_options(p)
    add_output_options(p)
    p.set_defaults(func=cmd_plan)


def _register_export(sub) -> None:
    p = sub.add_parser("export", help="write a run's labelled grasps for other tools (CSV, NPZ, JSON, ACRONYM HDF5)",
                       description="Write the grasps of a run with their labels (P_F, interval, clearance, epsilon, "
                                   "simulated success per condition) in the mesh file's frame, in the layouts "
                                   "`dexsim simulate --grasps` reads (docs/formats.md).")
    p.add_argument("run", type=Path, help="a run folder")
    p.add_argument("--out", type=Path, required=True,
                   help="a file (one object) or a folder (one file per object)")
    p.add_argument("--format", choices=sorted(set(FORMATS.values())),
                   help="default: from the file's suffix; hdf5 for a folder")
    p.add_argument("--frame", choices=tuple(FRAMES),
                   help="gripper frame convention (default center; franka_hand for HDF5, as ACRONYM)")
    p.add_argument("--objects", nargs="+", metavar="NAME", help="only these objects")
    p.add_argument("--selected", action="store_true", help="only the grasps the selection stage chose")
    add_output_options(p)
    p.set_defaults(func=cmd_export)


def _register_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="label, select, simulate in both engines, and report (the main job)",
                       description="Run the sweep a TOML config describes (see experiments/configs/): label "
                                   "candidates' P_F, execute the selected grasps in PyBullet and MuJoCo under the "
                                   "same noise draws, store everything in a run folder and write the correlation "
                                   "report. Interrupted runs resume.")
    p.add_argument("config", type=Path, help="sweep config (TOML)")
    add_set_option(p, "executor.kind=ray")
    p.add_argument("--out", type=Path, help="run folder (default results/<config name>)")
    _add_redo_option(p)
    add_output_options(p)
    p.set_defaults(func=cmd_sweep)


def _register_demo(sub) -> None:
    p = sub.add_parser("demo", help="run the main job on the bundled objects",
                       description="Sweep the bundled pybullet_data objects (experiments/configs/demo.toml): label "
                                   "P_F, execute a stratified sample of grasps in PyBullet and MuJoCo under the same "
                                   "draws, film the best and worst grasps, write the report.")
    p.add_argument("--out", type=Path, default=Path("results/demo"), help="run folder (default results/demo)")
    add_output_options(p)
    p.set_defaults(func=cmd_demo)


def _register_report(sub) -> None:
    p = sub.add_parser("report", help="write the correlation report of a simulated run",
                       description="Correlation of analytic P_F with simulated success for a run folder with "
                                   "simulated trials: HTML page, PNG plots and CSV tables in RUN/report/.")
    p.add_argument("run", type=Path, help="a run folder (from `dexsim simulate` or `dexsim sweep`)")
    p.add_argument("--bootstrap", type=positive_int, default=1000,
                   help="bootstrap resamples for intervals (default 1000)")
    p.add_argument("--videos", type=non_negative_int, default=0, metavar="N",
                   help="also film the N most surprising trials (the page shows those filmed before too)")
    p.add_argument("--cache", type=Path, help="collision-asset cache folder (default: the run's)")
    add_output_options(p)
    p.set_defaults(func=cmd_report)


def _register_replay(sub) -> None:
    p = sub.add_parser("replay", help="render one simulated trial (or an object's best and worst grasp) to an mp4",
                       description="Run one (object, grasp, draw) trial of a run folder with an off-screen camera. "
                                   "Without --grasp: the object's best and worst grasp by P_F on one draw, PyBullet "
                                   "and MuJoCo side by side.")
    p.add_argument("run", type=Path, help="a run folder")
    p.add_argument("--object", required=True)
    p.add_argument("--grasp", type=int, help="grasp id (default: the best and the worst grasp by P_F, both engines)")
    p.add_argument("--draw", type=int, help="label draw index (default: the nominal pose and the mean friction; "
                                            "without --grasp: draw 0)")
    p.add_argument("--engine", choices=list(ENGINES), default="mujoco", help="default mujoco")
    p.add_argument("--out", type=Path, required=True, help="the mp4 to write (.mp4 is added to a name without one)")
    _add_sim_options(p)
    add_output_options(p)
    p.set_defaults(func=cmd_replay)


def _register_objects(sub) -> None:
    p = sub.add_parser("objects", help="list the bundled objects")
    p.add_argument("--manifest", type=Path, default=BUNDLED_MANIFEST)
    add_output_options(p)
    p.set_defaults(func=cmd_objects)


def register(sub) -> None:
    for command in (_register_label, _register_simulate, _register_plan, _register_export, _register_sweep,
                    _register_demo, _register_report, _register_replay, _register_objects):
        command(sub)
