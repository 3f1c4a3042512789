"""`dexsim export RUN`: a run's labelled grasps, in the mesh file's frame, in the layouts
planning.grasp_io reads (CSV, NPZ, JSON, ACRONYM's HDF5), with every per-grasp label as a
column: P_F and its interval, the clearance and epsilon, and the simulated success rate of
each simulated condition."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.pipeline.label import grasps_from_table, labelled_objects
from experiments.run import schema
from experiments.run.errors import UsageError
from experiments.run.store import RunFolderError
from planning.grasp_io import FORMATS, export_grasps
from planning.mesh import load_prepared

LABEL_COLUMNS = ("pf", "pf_ci_low", "pf_ci_high", "pf_clear", "epsilon", "selected")
SUFFIX = {"csv": ".csv", "npz": ".npz", "json": ".json", "hdf5": ".h5"}


def _success_columns(run: Path, name: str, ids: np.ndarray) -> dict[str, np.ndarray]:
    """success_<engine>[_<variant>][_<protocol>][_<noise>] (NaN for grasps not simulated)."""
    trials = schema.read(run, schema.GRASP_TRIALS, required=False)
    trials = trials[trials.object == name]
    out = {}
    for (noise, engine, variant, protocol), g in trials.groupby(["noise", "engine", "variant", "protocol"]):
        key = "_".join(x for x in ("success", engine, "" if variant == "default" else variant,
                                   "" if protocol == "lift" else protocol, "" if noise == "full" else noise) if x)
        out[key] = g.set_index("grasp_id").success_rate.reindex(ids).to_numpy(float)
    return out


def export_run(run: str | Path, out: str | Path, format: str | None = None, frame: str | None = None,
               objects: list[str] | None = None, selected_only: bool = False) -> list[Path]:
    """Write the grasps of a run's objects to ``out``: a file when one object is exported and
    ``out`` has a grasps-file suffix, else one file per object in the folder ``out``
    (``<object>.<format>``, default HDF5). Returns the files written. Raises RunFolderError."""
    run, out = Path(run), Path(out)
    names = labelled_objects(run)
    if objects:
        unknown = sorted(set(objects) - set(names))
        if unknown:
            raise RunFolderError(f"{run}: no labelled object {unknown[0]!r} (have: {', '.join(names) or 'none'})")
        names = [n for n in names if n in set(objects)]
    if not names:
        raise RunFolderError(f"{run}: no labelled objects to export")
    single = out.suffix.lower() in FORMATS
    if not single and out.suffix and not out.is_dir():
        raise UsageError(f"{out}: not a grasps file ({', '.join(sorted(FORMATS))}) nor a folder; give a file with "
                         "one of those suffixes (one object) or a folder name without a suffix")
    if not single and out.exists() and not out.is_dir():
        raise UsageError(f"{out}: exists and is not a folder; give a folder (one file per object) or a grasps file")
    if single and len(names) > 1:
        raise RunFolderError(f"{out}: {len(names)} objects to export; give a folder, or one object with --objects")
    fmt = format or (FORMATS[out.suffix.lower()] if single else "hdf5")
    grasps = schema.read(run, schema.GRASPS)
    written = []
    for name in names:
        rows = grasps[grasps.object == name].sort_values("grasp_id")
        if selected_only:
            rows = rows[rows.selected]
        if rows.empty:
            continue
        columns = {"grasp_id": rows.grasp_id.to_numpy(float)}
        columns |= {c: rows[c].to_numpy(float) for c in LABEL_COLUMNS}
        columns |= _success_columns(run, name, rows.grasp_id.to_numpy())
        obj = load_prepared(run / "objects" / name / "prepared")
        path = out if single else out / f"{name}{SUFFIX[fmt]}"
        export_grasps(path, grasps_from_table(rows), obj, columns, frame, fmt)
        written.append(path)
    return written
