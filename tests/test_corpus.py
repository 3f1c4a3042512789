"""The procedural corpus: closed solids of household size, a pure function of (category, index, seed)."""

from __future__ import annotations

import numpy as np
import pytest

from planning.corpus import CATEGORIES, CATEGORY_NAMES, SurfaceNoise, generate, object_name
from planning.mesh import PrepareConfig, prepare_mesh
from planning.sdf import SdfConfig

# Surface noise moves points by at most waves * amplitude = ~1 % of the longest side.
_NOISE_SLACK = 0.012


def test_at_least_twelve_categories_with_the_ones_the_issue_names():
    assert len(CATEGORY_NAMES) >= 12
    for name in ("box", "can", "bottle", "spray_bottle", "mug", "bowl", "flower_pot", "cone", "sphere",
                 "ellipsoid", "torus", "capsule", "l_bracket", "t_bracket", "wedge", "drill"):
        assert name in CATEGORIES


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_every_category_gives_closed_solids_in_its_size_range(category):
    lo, hi = CATEGORIES[category].longest
    for index in range(4):
        mesh = generate(category, index, seed=3)
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume > 0
        # A closed, consistently wound, outward solid has Euler characteristic 2 - 2 genus.
        assert mesh.euler_number in (2, 0, -2)
        ext = np.sort(mesh.extents)
        assert lo * (1 - _NOISE_SLACK) <= ext[2] <= hi * (1 + _NOISE_SLACK), (index, ext)
        # Household and graspable: a side no wider than the 100 mm opening, nothing paper-thin.
        assert 0.004 < ext[0] <= 0.11, (index, ext)
        assert len(mesh.faces) < 8000


def test_same_arguments_give_the_same_mesh_and_others_differ():
    a = generate("mug", 5, seed=1)
    b = generate("mug", 5, seed=1)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert not np.allclose(np.sort(generate("mug", 6, seed=1).extents), np.sort(a.extents))
    assert not np.allclose(np.sort(generate("mug", 5, seed=2).extents), np.sort(a.extents))


def test_surface_noise_is_mild_and_keeps_the_shape():
    clean = generate("sphere", 0, noise=None)
    noisy = generate("sphere", 0)
    r_clean = np.linalg.norm(clean.vertices - clean.vertices.mean(axis=0), axis=1)
    r_noisy = np.linalg.norm(noisy.vertices - clean.vertices.mean(axis=0), axis=1)
    radius = r_clean.mean()
    assert np.ptp(r_clean) < 1e-3 * radius
    # Noticeable but mild: the radius varies by more than 0.1 % and less than 3 % of itself.
    assert 1e-3 * radius < np.ptp(r_noisy) < 0.03 * 2 * radius
    assert abs(noisy.volume / clean.volume - 1) < 0.03


def test_a_too_strong_noise_is_refused():
    with pytest.raises(ValueError, match="Jacobian"):
        SurfaceNoise(waves=8, amplitude=0.01)


def test_unknown_category_names_the_known_ones():
    with pytest.raises(KeyError, match="bottle"):
        generate("teapot", 0)


def test_corpus_objects_prepare_watertight_without_rescaling_most():
    # rescale on, as the database build has it: these objects fit the gripper without it
    coarse = PrepareConfig(rescale=True, sdf=SdfConfig(resolution=24, padding=2))
    rescaled = 0
    for category in ("mug", "spray_bottle", "drill", "bowl"):
        obj = prepare_mesh(generate(category, 0), object_name(category, 0), coarse)
        assert obj.watertight and obj.mass.method == "mesh"
        rescaled += any("rescaled" in n for n in obj.notes)
    assert rescaled == 0
    assert object_name("mug", 7) == "mug_0007"
