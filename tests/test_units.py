"""Units and size: a file's unit is detected or refused, never silently resized; given units convert;
objects keep their true size unless rescaling is asked for."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planning.database import DatabaseConfig
from planning.mesh import MeshError, PrepareConfig, prepare_file, prepare_mesh
from planning.sdf import SdfConfig
from planning.units import UNITS, narrowest_width, plausible_units, resolve_units, width_note

SDF = SdfConfig(resolution=24)


def _config(**kw) -> PrepareConfig:
    return PrepareConfig(sdf=SDF, **kw)


# The cases, built at their sizes in file units.
def butter_pack_cm():
    return trimesh.creation.box((10.3, 5.3, 2.4))               # a scanned butter pack, centimetres


def soup_can_cm():
    return trimesh.creation.cylinder(radius=3.5, height=6.0, sections=48)     # 70 mm across, 60 mm tall, in cm


def mug_m():
    return trimesh.creation.cylinder(radius=0.045, height=0.095, sections=48)  # 90 mm mug, metres


def wine_bottle_m():
    return trimesh.creation.cylinder(radius=0.038, height=0.30, sections=48)   # 76 mm x 300 mm, metres


@pytest.mark.parametrize("longest, expected", [
    (0.15, ("m",)),                    # a metre mug
    (0.45, ("m", "inch")),             # metres, or an 11 mm inch part: metres wins, see detect
    (3.0, ("cm", "inch")),             # 30 mm or 76 mm
    (10.3, ("cm", "mm", "inch")),      # the butter pack: 103 mm, 10.3 mm or 262 mm
    (30.0, ("cm", "mm")),              # 300 mm or 30 mm
    (70.0, ("mm",)),                   # a millimetre CAD part (cm: 0.7 m is no hand-held guess)
    (600.0, ()),                       # nothing: 600 m, 6 m, 0.6 m, 15 m
    (0.001, ()),                       # a 1 mm object in metres is none of them either
])
def test_plausible_units_known_answers(longest, expected):
    assert plausible_units(longest) == expected


def test_detection_keeps_metres_and_guesses_only_one_other_unit():
    assert resolve_units(0.15, "auto", "f").unit == "m"
    assert resolve_units(0.45, "auto", "f").unit == "m"          # metres win a tie: never a resize
    report = resolve_units(70.0, "auto", "f")
    assert (report.unit, report.how, report.factor) == ("mm", "detected", 0.001)
    assert "70 mm" in report.describe() and "in cm" in report.describe()
    assert report.sizes == pytest.approx({"m": 70.0, "cm": 0.7, "mm": 0.07, "inch": 1.778})
    assert report.plausible == ("mm",) and report.detected == "mm"
    given = resolve_units(3.0, "inch", "f")
    assert (given.unit, given.how, given.detected) == ("inch", "given", None)


def test_butter_pack_in_centimetres_is_refused_naming_the_units_and_the_flag():
    with pytest.raises(MeshError) as info:
        prepare_mesh(butter_pack_cm(), "butter", _config(), source="butter.obj")
    message = str(info.value)
    assert message.startswith("butter.obj: unit unclear")
    assert "cm (103 mm)" in message and "mm (10.3 mm)" in message and "inch (262 mm)" in message
    assert "--units" in message and "\n" not in message


def test_given_units_convert_the_butter_pack_to_its_true_size():
    obj = prepare_mesh(butter_pack_cm(), "butter", _config(units="cm"))
    assert np.allclose(obj.extents, [0.024, 0.053, 0.103], atol=1e-9)
    assert obj.mass.mass == pytest.approx(0.103 * 0.053 * 0.024 * 1000.0)      # 131 g, not 4.42 kg
    assert obj.scale == pytest.approx(0.01) and obj.unit_scale == pytest.approx(0.01) and obj.rescale == 1.0
    assert obj.units.how == "given" and not any("rescaled" in n for n in obj.notes)
    inch = prepare_mesh(butter_pack_cm(), "butter", _config(units="inch"))
    assert np.allclose(inch.extents, np.array([2.4, 5.3, 10.3]) * 0.0254, atol=1e-9)


def test_a_centimetre_file_is_never_silently_resized(tmp_path):
    path = tmp_path / "soup.stl"
    soup_can_cm().export(path)
    with pytest.raises(MeshError, match=r"unit unclear.*cm \(70 mm\).*inch \(178 mm\).*--units"):
        prepare_file(path, config=_config())
    # with the database's rescale on, the unit is still refused rather than fitted to the gripper
    with pytest.raises(MeshError, match="unit unclear"):
        prepare_file(path, config=_config(rescale=True))
    # the old hint's 0.001 makes a 7 mm can: no unit gives a graspable size, and as given it is too small
    with pytest.raises(MeshError, match="no unit gives a graspable size"):
        prepare_file(path, config=_config(scale=0.001))
    with pytest.raises(MeshError, match="too small to grasp: its longest side is 7 mm"):
        prepare_file(path, config=_config(scale=0.001, units="m"))
    obj = prepare_file(path, config=_config(units="cm"))
    assert obj.extents.max() == pytest.approx(0.07, rel=1e-6)


@pytest.mark.parametrize("make, size", [(mug_m, (0.09, 0.09, 0.095)), (wine_bottle_m, (0.076, 0.076, 0.30))])
def test_metre_meshes_keep_their_size(make, size):
    obj = prepare_mesh(make(), "m", _config())
    assert obj.units.unit == "m" and obj.units.how == "detected"
    assert obj.scale == 1.0 and obj.rescale == pytest.approx(1.0)
    assert np.allclose(np.sort(obj.extents), np.sort(size), rtol=2e-3)
    assert not any("rescaled" in n or "units" in n for n in obj.notes)


def test_millimetre_files_are_detected_and_converted_with_a_note(tmp_path):
    path = tmp_path / "box_mm.stl"
    trimesh.creation.box((40.0, 50.0, 70.0)).export(path)
    obj = prepare_file(path, config=_config())
    assert np.allclose(obj.extents, [0.04, 0.05, 0.07], atol=1e-9)
    assert obj.units.unit == "mm" and obj.scale == pytest.approx(0.001)
    assert any(n.startswith("units: mm (detected)") and "converted" in n for n in obj.notes)
    # the transform takes the file's coordinates in metres to the principal frame
    file_m = np.asarray(trimesh.load(path, force="mesh").vertices) * obj.unit_scale
    back = trimesh.transform_points(file_m, obj.transform)
    assert np.abs(np.sort(back, axis=0) - np.sort(np.asarray(obj.mesh.vertices), axis=0)).max() < 1e-12


def test_units_given_against_the_evidence_are_applied_with_a_note():
    obj = prepare_mesh(trimesh.creation.box((0.04, 0.05, 0.07)), "box", _config(units="inch", scale=10.0))
    assert obj.extents.max() == pytest.approx(0.07 * 10 * 0.0254)
    assert any("as given, though its size suggests m" in n for n in obj.notes)


def test_a_one_millimetre_object_is_refused_with_its_size():
    tiny = trimesh.creation.box((0.001, 0.0008, 0.0005))
    with pytest.raises(MeshError, match=r"no unit gives a graspable size: its longest side is 0\.001 file units"):
        prepare_mesh(tiny, "tiny", _config(), source="tiny.stl")
    with pytest.raises(MeshError, match=r"^tiny.stl: too small to grasp: its longest side is 1 mm, under "
                                        r"prepare.min_extent = 10 mm"):
        prepare_mesh(tiny, "tiny", _config(units="m"), source="tiny.stl")


def test_an_object_beyond_two_metres_is_not_an_object():
    with pytest.raises(MeshError, match=r"not a graspable object: its longest side is 3 m \(in m\)|"
                                        r"not a graspable object: its longest side is 3 m"):
        prepare_mesh(trimesh.creation.box((0.5, 1.0, 3.0)), "shed", _config(units="m"))


def test_rescale_is_an_explicit_option_and_noted():
    big = trimesh.creation.box((0.2, 0.3, 0.4))
    kept = prepare_mesh(big, "big", _config())
    assert np.allclose(kept.extents, [0.2, 0.3, 0.4]) and kept.scale == 1.0
    assert any("narrowest width 200 mm exceeds the 100 mm opening" in n for n in kept.notes)
    fitted = prepare_mesh(big, "big", _config(rescale=True))
    assert fitted.extents.min() == pytest.approx(0.08)                  # 80 % of the 100 mm opening
    assert fitted.scale == pytest.approx(0.4) and fitted.rescale == pytest.approx(0.4)
    assert fitted.unit_scale == pytest.approx(1.0)
    assert any(n.startswith("rescaled by 0.4 (prepare.rescale)") for n in fitted.notes)
    small = prepare_mesh(trimesh.creation.box((0.03, 0.3, 0.4)), "small", _config(rescale=True))
    assert small.scale == 1.0 and not any("rescaled" in n for n in small.notes)


def test_the_database_build_rescales_and_labelling_does_not():
    assert DatabaseConfig().prepare.rescale is True
    assert PrepareConfig().rescale is False and PrepareConfig().units == "auto"


def test_narrowest_width_of_known_shapes():
    box = trimesh.creation.box((0.03, 0.05, 0.07))
    box.apply_transform(trimesh.transformations.random_rotation_matrix(np.random.default_rng(1).random(3)))
    assert narrowest_width(box.convex_hull) == pytest.approx(0.03, abs=1e-9)     # a face normal: exact
    # a regular tetrahedron's narrowest width lies between opposite edges: a / sqrt(2); the
    # sampled directions bound it from above within 0.3 % of the diameter
    a = 0.1
    tet = trimesh.Trimesh(np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) * a / (2 * 2 ** 0.5),
                          [[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]).convex_hull
    w = narrowest_width(tet)
    assert a / 2 ** 0.5 <= w + 1e-12 and w < a / 2 ** 0.5 + 0.003 * a


def test_wide_objects_keep_their_size_with_a_note_naming_both_sizes():
    # an open tray 160 mm wide: only its 5 mm walls fit the jaws
    outer = trimesh.creation.box((0.16, 0.16, 0.05))
    inner = trimesh.creation.box((0.15, 0.15, 0.05))
    inner.apply_translation([0, 0, 0.005])
    tray = trimesh.boolean.difference([outer, inner], engine="manifold")
    assert narrowest_width(tray.convex_hull) == pytest.approx(0.05, abs=1e-9)      # its height
    assert width_note(tray, 0.10) == ""
    assert "narrowest width 50 mm exceeds the 40 mm opening" in width_note(tray, 0.04)
    # a 60 mm slab: the narrowest width decides, not the 200 mm sides
    slab = trimesh.creation.box((0.06, 0.2, 0.2))
    assert width_note(slab, 0.07) == "" and "narrowest width 60 mm" in width_note(slab, 0.05)


def test_config_names_the_bad_key():
    for kwargs, key in [({"scale": 0}, "scale"), ({"scale": -1}, "scale"), ({"scale": float("nan")}, "scale"),
                        ({"units": "feet"}, "units"), ({"geometry": "both"}, "geometry"),
                        ({"min_extent": 0.6}, "min_extent")]:
        with pytest.raises(ValueError, match=key):
            PrepareConfig(**kwargs)
    assert set(UNITS) == {"m", "cm", "mm", "inch"}
