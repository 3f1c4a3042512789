"""Grip-force calibration in both engines: a box grasped through its centre of mass from above and from
the side is held iff the grip force reaches the predicted m (g + a) / (2 mu), within the stated band;
it does not creep when squeezed harder; and MuJoCo's fingers close and stall cleanly at low forces."""

from __future__ import annotations

import math

import pytest

from sim.calibration import DIRECTIONS, ThresholdSearch, box_grasp, holding_thresholds, calibration_box, close_trial
from sim.trial import HELD

# The band the measured threshold must fall in, as a ratio to the prediction with the lift's acceleration.
BAND = (0.90, 1.15)
ENGINES = ("mujoco", "pybullet")


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    return holding_thresholds(ENGINES, DIRECTIONS, multiples=(BAND[0] - 0.05, BAND[1] + 0.05, 1.5, 3.0),
                     cache_dir=tmp_path_factory.mktemp("collision"), search=ThresholdSearch(resolution=0.01))


def test_one_row_per_engine_and_direction(rows):
    assert [(r.engine, r.direction) for r in rows] == [(e, d) for e in ENGINES for d in DIRECTIONS]
    for r in rows:
        # 1 kg at mu 0.5, lifted with a peak acceleration of 10 / sqrt(3) * 0.1 m / 0.75 s^2 = 1.03 m/s^2.
        assert r.predicted_force == pytest.approx(1.0 * (9.81 + 1.0264) / (2 * 0.5), rel=1e-3)
        assert r.static_force == pytest.approx(9.81)


@pytest.mark.parametrize("index", range(len(ENGINES) * len(DIRECTIONS)))
def test_held_iff_the_grip_force_reaches_the_prediction(rows, index):
    r = rows[index]
    assert BAND[0] <= r.threshold_ratio <= BAND[1], r
    below, above, x15, x3 = r.outcomes
    assert below != HELD and above == HELD and x15 == HELD and x3 == HELD, r


@pytest.mark.parametrize("index", range(len(ENGINES) * len(DIRECTIONS)))
def test_no_creep_when_squeezed_harder(rows, index):
    r = rows[index]
    assert r.slip[3] < 0.005 and r.rotation[3] < math.radians(3), r          # at 3x
    assert r.slip[2] < 0.005 and r.rotation[2] < math.radians(3), r          # at 1.5x


@pytest.mark.parametrize("force", [5.0, 1.0])
def test_mujoco_closes_and_stalls_at_low_grip_forces(force, tmp_path):
    out = close_trial("mujoco", force, cache_dir=tmp_path)
    assert out.stage in ("closed", "held"), out
    assert out.closed_gap == pytest.approx(0.050, abs=5e-4)


def test_calibration_box_and_grasps_are_what_they_say():
    box = calibration_box(2.0, 0.10)
    assert box.mass.mass == pytest.approx(2.0) and abs(box.mass.com).max() < 1e-9
    assert box_grasp("top", 0.10).approach == pytest.approx([0, 0, -1.0])
    with pytest.raises(ValueError, match="direction"):
        box_grasp("bottom", 0.10)
