"""Real robot trials in: a grasps file with the object's pose and each trial's outcome, run end to end.

The trials are synthetic and a closed form decides them: a 0.2 kg box grasped from the side through its
centre of mass by coupled fingers squeezing 1.5 N each, at friction 0.5, with the scene tilted by theta
about the approach (so the closing axis leans up by theta). The fingers share 2F whatever the tilt, so
friction carries the weight's in-plane part while 2 mu F >= m (g + a) cos(theta): dropped below
46.2 degrees, held above. The poses are logged as a measuring system would, a little off orthonormal."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from experiments.cli import main

MASS, MU, GRIP, LIFT = 0.2, 0.5, 1.5, 1.0264       # kg, -, N per finger, m/s^2 (the lift's peak)
TILTS = np.linspace(0.0, 70.0, 15)


def _held(theta_deg: float) -> bool:
    return 2 * MU * GRIP >= MASS * (9.81 + LIFT) * math.cos(math.radians(theta_deg))


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    d = tmp_path_factory.mktemp("real")
    trimesh.creation.box((0.04, 0.05, 0.08)).export(d / "box.stl")
    grasp = np.eye(4)
    grasp[:3, 0], grasp[:3, 2] = [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]           # across x, from the side
    grasp[:3, 1] = np.cross(grasp[:3, 2], grasp[:3, 0])
    rng = np.random.default_rng(0)
    rows = []
    for theta in TILTS:
        obj = np.eye(4)
        obj[:3, :3] = Rotation.from_euler("y", -math.radians(theta)).as_matrix()
        obj[:3, 3] = [0.4, 0.1, 0.2]                                           # where it stood in the cell
        pose = obj @ grasp
        row = {c: pose[i, 3] for i, c in enumerate("xyz")}
        measured = pose[:3, :3] + rng.uniform(-0.01, 0.01, (3, 3))             # logged, not exact
        row |= {f"r{i}{j}": measured[i, j] for i in range(3) for j in range(3)}
        q = Rotation.from_matrix(obj[:3, :3]).as_quat()
        row |= {f"object_{c}": obj[i, 3] for i, c in enumerate("xyz")}
        row |= {"object_qw": q[3], "object_qx": q[0], "object_qy": q[1], "object_qz": q[2]}
        rows.append(row | {"width": 0.10, "success": int(_held(theta))})
    with open(d / "trials.csv", "w") as fh:
        fh.write(f"# frame: center\n# object_mass: {MASS}\n")
        pd.DataFrame(rows).to_csv(fh, index=False)
    return d


@pytest.fixture(scope="module")
def run(trials):
    noise = [f"label.noise.{k}=0" for k in ("object_translation", "object_rotation", "gripper_translation",
                                             "gripper_rotation", "friction_std")]
    args = ["simulate", str(trials / "box.stl"), "--grasps", str(trials / "trials.csv"), "--out",
            str(trials / "run"), "--draws", "2", "--engine", "mujoco", "--executor", "serial", "--quiet",
            "--cache", str(trials / "cache"), "--set", f'label.grips=[{{mode = "absolute", force = {GRIP}}}]',
            *[x for s in noise for x in ("--set", s)]]
    return args


def test_the_closed_form_decides_the_synthetic_trials():
    assert [_held(t) for t in TILTS] == [t > 46.2 for t in TILTS]


def test_real_trials_run_end_to_end_with_their_agreement(run, trials, capsys):
    assert main(run) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "against 15 real trials of 15 grasps (real success 0.33" in out
    line = next(x for x in out.splitlines() if x.strip().startswith("mujoco (simulated success rate)"))
    accuracy = float(line.split("accuracy")[1].split()[0])
    auc = float(line.split("ROC-AUC")[1].split()[0])
    assert accuracy >= 0.85 and auc >= 0.85, line
    assert "15 of 15 grasp rotations were" in captured.err          # the measured poses, made exact, said so
    objects = pd.read_parquet(trials / "run" / "objects.parquet")
    assert objects.mass.iloc[0] == pytest.approx(MASS) and "mass 200 g from the grasps file" in objects.notes.iloc[0]
    assert "rotations were" in objects.notes.iloc[0]
    grasps = pd.read_parquet(trials / "run" / "grasps.parquet")
    assert grasps.real_trials.sum() == 15 and grasps.real_successes.sum() == sum(_held(t) for t in TILTS)
    tilt = 2 * np.degrees(np.arccos(np.clip(grasps.world_qw.to_numpy(), -1, 1)))
    assert np.allclose(tilt, TILTS, atol=1.5)                     # each trial's object stood as it was measured
    agreement = pd.read_csv(trials / "run" / "report" / "real_agreement.csv")
    assert {"mujoco (simulated success rate)", "force closure (paper soft finger)"} <= set(agreement.judge)
    page = (trials / "run" / "report" / "index.html").read_text()
    assert "Real robot trials" in page and page.index("Real robot trials") < page.index("Main conditions")
