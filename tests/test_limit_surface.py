"""Pad pressure models: the closed-form limit surface of a uniform rectangle against brute-force quadrature,
known values, and the largest off-centre load two pads hold."""

from __future__ import annotations

import numpy as np
import pytest

from planning.limit_surface import (Patch, grid_points, largest_offset, limit_curve, line_contact_offset,
                                    points_wrench, rectangle_wrench, torque_at_force)

HALF = (0.011, 0.020)              # the PR2's seated patch on the torque test's box: 22 x 40 mm


def _quadrature(half, n=600):
    """Midpoints (n^2, 2) of an n x n partition of the rectangle: uniform pressure, the slow way."""
    ys = (np.arange(n) + 0.5) / n * 2 * half[0] - half[0]
    zs = (np.arange(n) + 0.5) / n * 2 * half[1] - half[1]
    yy, zz = np.meshgrid(ys, zs, indexing="ij")
    return np.stack([yy.ravel(), zz.ravel()], axis=1)


@pytest.mark.parametrize("centre", [(0.0, 0.0), (0.004, 0.0), (0.03, 0.002), (-0.004, 0.013), (0.2, -0.1)])
def test_the_closed_form_rectangle_matches_quadrature(centre):
    pts = _quadrature(HALF)
    force, torque = rectangle_wrench(HALF, np.array([centre]))
    ref_force, ref_torque = points_wrench(pts, np.ones(len(pts)), np.array([centre]))
    np.testing.assert_allclose(force, ref_force, atol=2e-5)
    np.testing.assert_allclose(torque, ref_torque, rtol=2e-5, atol=1e-9)


def test_known_torsion_arms():
    # A square of side a: mean distance from its centre (sqrt(2) + asinh(1)) / 6 a = 0.38260 a.
    assert Patch((0.01, 0.01)).torsion_arm() == pytest.approx((np.sqrt(2) + np.arcsinh(1)) / 6 * 0.01, rel=1e-9)
    # Four corners: the half diagonal.
    assert Patch((0.022, 0.040), "corners").torsion_arm() == pytest.approx(np.hypot(0.011, 0.020))
    # A thin strip of length L: L / 4.
    assert Patch((1e-7, 0.04)).torsion_arm() == pytest.approx(0.01, rel=1e-4)


def test_the_limit_curve_runs_from_pure_torsion_to_pure_sliding_and_is_concave():
    patch = Patch((0.022, 0.040))
    shares, torques = limit_curve(patch, load_axis=1, n=41)
    assert torques[0] == pytest.approx(patch.torsion_arm()) and torques[-1] == 0.0
    assert np.all(np.diff(torques) < 0)
    # A limit surface is convex: its section bulges above every chord.
    assert np.all(torques[1:-1] >= 0.5 * (torques[:-2] + torques[2:]) - 1e-12)
    # It lies inside the elliptic cone through the same two points (MuJoCo's point contact with torsion is
    # optimistic for a rectangle, in both directions), and so inside the box model's.
    ellipse = patch.torsion_arm() * np.sqrt(1.0 - shares ** 2)
    for axis in (0, 1):
        _, section = limit_curve(patch, load_axis=axis, n=41)
        assert np.all(section <= ellipse + 1e-12)
        assert np.all(section[1:-1] < ellipse[1:-1])


def test_largest_offset_against_its_bounds_and_the_models():
    patch = (0.022, 0.040)
    for k in (1.2, 1.5, 3.0, 12.7):
        for axis in (0, 1):
            uniform = largest_offset(k, patch, axis)
            corners = largest_offset(k, patch, axis, "corners")
            box = largest_offset(k, patch, axis, "box")
            assert uniform < box and uniform < corners                      # spreading the pressure loses torque
            assert box == pytest.approx(k * Patch(patch).torsion_arm())
    # The closed forms for the 22 x 40 mm patch, a grasp from above (load along the pad's length).
    assert largest_offset(1.5, patch, 1) == pytest.approx(0.01312, abs=5e-5)
    assert largest_offset(3.0, patch, 1) == pytest.approx(0.03402, abs=5e-5)
    assert largest_offset(1.5, patch, 1, "corners") == pytest.approx(0.02406, abs=5e-5)
    assert largest_offset(3.0, patch, 1, "corners") == pytest.approx(0.06354, abs=5e-5)
    # Across the pad the same patch resists less at 1.5x: its long side is along the lever.
    assert largest_offset(1.5, patch, 0) == pytest.approx(0.01119, abs=5e-5)
    # A fine grid of points converges to uniform pressure.
    fine = Patch(patch, "grid", (41, 81))
    assert largest_offset(1.5, fine, 1) == pytest.approx(largest_offset(1.5, patch, 1), rel=0.03)


def test_largest_offset_is_zero_without_a_margin_and_checks_its_inputs():
    assert largest_offset(1.0, (0.02, 0.02), 1) == 0.0
    assert largest_offset(0.5, (0.02, 0.02), 0) == 0.0
    with pytest.raises(ValueError, match="load_axis"):
        largest_offset(2.0, (0.02, 0.02), 2)
    with pytest.raises(ValueError, match="pressure model"):
        Patch((0.02, 0.02), "hertz")
    with pytest.raises(ValueError, match="share"):
        torque_at_force(Patch((0.02, 0.02)), 1.5, 1)


def test_torque_at_force_equals_a_brute_force_search_over_rotation_centres():
    # Scanning rotation centres over a grid of the plane and keeping those whose force lands on the share.
    patch = Patch((0.022, 0.040))
    share = 0.6
    ys = np.linspace(-0.2, 0.2, 4001)
    forces, torques = patch.wrench(np.stack([ys, np.zeros_like(ys)], axis=1))
    near = np.abs(np.abs(forces[:, 1]) - share) < 2e-3
    assert np.abs(torques[near]).max() == pytest.approx(torque_at_force(patch, share, 1), rel=5e-3)


def test_the_line_contact_closed_form():
    assert line_contact_offset(1.5, 0.02) == pytest.approx(0.01)
    assert line_contact_offset(1.0, 0.02) == 0.0
    assert grid_points((0.01, 0.02), (1, 1)).tolist() == [[0.0, 0.0]]
