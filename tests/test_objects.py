"""Object sources: files, folders (robot files' own meshes left out, empty folders kept as a failing
source), manifests with units and geometry, and options checked with one clear line."""

from __future__ import annotations

import pytest
import trimesh

from experiments.run.config import ConfigError
from experiments.run.objects import (ObjectSource, load_manifest, prepare_config_for, pybullet_data_path,
                                     sources_from_paths)
from planning.mesh import MeshError, PrepareConfig, prepare_file

URDF = ('<robot name="r"><link name="a"><visual><geometry><mesh filename="meshes/body.stl"/></geometry></visual>'
        '</link></robot>')


def test_a_folder_lists_robot_files_without_their_meshes(tmp_path):
    (tmp_path / "meshes").mkdir()
    trimesh.creation.box((0.04, 0.05, 0.06)).export(tmp_path / "meshes" / "body.stl")
    (tmp_path / "thing.urdf").write_text(URDF)
    trimesh.creation.icosphere(radius=0.03).export(tmp_path / "ball.obj")
    (tmp_path / "scene.xml").write_text("<mujoco><worldbody><geom type='box' size='0.02 0.02 0.02'/>"
                                        "</worldbody></mujoco>")
    (tmp_path / "notes.xml").write_text("<notes/>")                  # an .xml that is not MJCF: not an object
    (tmp_path / "readme.txt").write_text("hello")
    sources = sources_from_paths([tmp_path])
    assert [(s.name, s.path.name) for s in sources] == [("ball", "ball.obj"), ("scene", "scene.xml"),
                                                        ("thing", "thing.urdf")]


def test_empty_folders_become_a_source_that_fails_clearly(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    words = tmp_path / "words"
    words.mkdir()
    (words / "readme.txt").write_text("no meshes")
    box = tmp_path / "box.stl"
    trimesh.creation.box((0.04, 0.05, 0.06)).export(box)
    sources = sources_from_paths([empty, box, words])
    assert [s.name for s in sources] == ["empty", "box", "words"]
    reasons = []
    for s in sources:
        try:
            prepare_file(s.path, s.name)
        except MeshError as exc:
            reasons.append(str(exc))
    assert reasons == [f"{empty}: an empty folder, not a mesh file",
                       f"{words}: a folder with no mesh or robot files in it (1 other file(s); looked for "
                       ".obj, .stl, .ply, .off, .glb, .gltf, .urdf, .xml, .mjcf)"]


def test_manifests_give_units_geometry_and_scale(tmp_path):
    trimesh.creation.box((10.3, 5.3, 2.4)).export(tmp_path / "butter.stl")
    manifest = tmp_path / "objects.toml"
    manifest.write_text('[[object]]\npath = "butter.stl"\nunits = "cm"\ncategory = "box"\n\n'
                        '[[object]]\nname = "duck"\npath = "pybullet_data:duck_vhacd.urdf"\ngeometry = "collision"\n')
    butter, duck = load_manifest(manifest)
    assert (butter.units, butter.category, duck.geometry) == ("cm", "box", "collision")
    assert duck.path == pybullet_data_path() / "duck_vhacd.urdf"
    config = prepare_config_for(butter, PrepareConfig(scale=2.0))
    assert (config.units, config.scale, config.geometry) == ("cm", 2.0, "visual")
    obj = prepare_file(butter.path, butter.name, prepare_config_for(butter, PrepareConfig()))
    assert obj.extents.max() == pytest.approx(0.103)
    # a manifest given among the paths is read as one
    assert [s.name for s in sources_from_paths([manifest])] == ["butter", "duck"]


@pytest.mark.parametrize("entry, expected", [
    ('path = "a.stl"\nscale = 0', "object 1: {d}/a.stl: scale must be a positive number"),
    ('path = "a.stl"\nscale = -1', "scale must be a positive number (file units to metres), got -1.0"),
    ('path = "a.stl"\nscale = "big"', "object 1 (a.stl): scale must be a number, got 'big'"),
    ('path = "a.stl"\nunits = "feet"', "units must be one of auto, m, cm, mm, inch, got 'feet'"),
    ('path = "a.stl"\ngeometry = "both"', "geometry must be one of visual, collision"),
    ('path = "a.stl"\ncolour = "red"', "object 1 needs 'path' and allows"),
])
def test_bad_manifest_entries_are_named(tmp_path, entry, expected):
    manifest = tmp_path / "m.toml"
    manifest.write_text("[[object]]\n" + entry + "\n")
    with pytest.raises(ConfigError) as info:
        load_manifest(manifest)
    message = str(info.value)
    assert message.startswith(f"{manifest}: ") and expected.format(d=tmp_path) in message, message


@pytest.mark.parametrize("kwargs, expected", [
    ({"scale": 0}, "--scale must be a positive number (file units to metres), got 0"),
    ({"scale": -1}, "--scale must be a positive number (file units to metres), got -1"),
    ({"units": "yards"}, "--units must be one of auto, m, cm, mm, inch"),
    ({"geometry": "x"}, "--geometry must be one of visual, collision"),
])
def test_bad_options_are_named(tmp_path, kwargs, expected):
    with pytest.raises(ConfigError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        sources_from_paths([tmp_path / "a.stl"], **kwargs)
    with pytest.raises(ConfigError):
        ObjectSource("a", tmp_path / "a.stl", kwargs.get("scale", 1.0), "", kwargs.get("units", ""),
                     kwargs.get("geometry", ""))


def test_the_bundled_manifest_still_loads():
    sources = load_manifest()
    assert len(sources) == 15 and all(s.path.is_file() and s.scale > 0 for s in sources)
