"""Objects from robot files: URDF and MJCF objects prepare exactly like the same mesh file;
primitives, joints, visual or collision geometry; pybullet_data's URDFs load directly; bad robot files."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import trimesh

from experiments.run.objects import pybullet_data_path
from planning.files.load import load_object
from planning.files.robots import load_mjcf, load_urdf
from planning.grasp import AntipodalConfig, sample_antipodal
from planning.mesh import MeshError, PrepareConfig, prepare_file
from planning.noise import NoiseModel
from planning.pf import estimate_pf
from planning.sdf import SdfConfig

CONFIG = PrepareConfig(sdf=SdfConfig(resolution=32))
BUNNY_SCALE = 0.075


@pytest.fixture(scope="module")
def bunny_dir(tmp_path_factory):
    """The raw bunny (file units, about 1.9 long) as an STL file."""
    d = tmp_path_factory.mktemp("bunny")
    m = trimesh.load(pybullet_data_path() / "bunny.obj", force="mesh", process=False)
    trimesh.Trimesh(m.vertices, m.faces, process=False).export(d / "bunny.stl")
    return d


URDF_BUNNY = """<?xml version="1.0"?>
<robot name="bunny">
  <link name="base"/>
  <joint name="mount" type="revolute">
    <parent link="base"/><child link="body"/>
    <origin xyz="0.3 -0.2 0.1" rpy="0.4 -1.1 2.0"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <link name="body">
    <inertial><mass value="0.25"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
    <visual>
      <origin xyz="0.01 0.02 -0.03" rpy="0.3 0.2 0.1"/>
      <geometry><mesh filename="bunny.stl" scale="{s} {s} {s}"/></geometry>
    </visual>
    <collision><geometry><box size="0.07 0.1 0.14"/></geometry></collision>
  </link>
</robot>
"""

MJCF_BUNNY = """<mujoco model="bunny">
  <compiler angle="degree"/>
  <asset><mesh name="bunny" file="bunny.stl" scale="{s} {s} {s}"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="bunny" pos="0.4 0.1 0.3" euler="20 -35 60">
      <freejoint/>
      <geom name="look" type="mesh" mesh="bunny" pos="0.01 0.02 0.03" euler="10 5 -15" contype="0" conaffinity="0"/>
      <geom name="hull" type="box" size="0.035 0.05 0.07"/>
    </body>
  </worldbody>
</mujoco>
"""


def _pf(obj, grasps):
    return estimate_pf(obj, grasps, NoiseModel(), seed=3, n_draws=20)[0].pf


@pytest.mark.parametrize("kind", ["urdf", "mjcf"])
def test_a_robot_file_object_prepares_like_its_mesh_file(bunny_dir, kind):
    robot = bunny_dir / f"bunny.{'urdf' if kind == 'urdf' else 'xml'}"
    robot.write_text((URDF_BUNNY if kind == "urdf" else MJCF_BUNNY).format(s=BUNNY_SCALE))
    mesh_obj = prepare_file(bunny_dir / "bunny.stl", "bunny", PrepareConfig(scale=BUNNY_SCALE, sdf=CONFIG.sdf))
    robot_obj = prepare_file(robot, "bunny", CONFIG)
    # the same prepared mesh, mass properties and SDF: the principal frame forgets the placement
    assert np.array_equal(robot_obj.mesh.faces, mesh_obj.mesh.faces)
    assert np.abs(robot_obj.mesh.vertices - mesh_obj.mesh.vertices).max() < 1e-9
    # the URDF's <inertial> mass is the object's (a uniform solid of its shape); the MJCF gives none
    mass = 0.25 if kind == "urdf" else mesh_obj.mass.mass
    assert robot_obj.mass.mass == pytest.approx(mass, rel=1e-9)
    assert robot_obj.mass.mass_from == ("file" if kind == "urdf" else "default")
    assert np.allclose(robot_obj.mass.com, mesh_obj.mass.com, atol=1e-9)
    assert np.allclose(robot_obj.mass.inertia / mass, mesh_obj.mass.inertia / mesh_obj.mass.mass, rtol=1e-8,
                       atol=1e-12)
    assert np.abs(robot_obj.sdf.values - mesh_obj.sdf.values).max() < 1e-9
    assert robot_obj.units.unit == "m" and robot_obj.units.how == "declared"
    # and so the same grasps and the same P_F
    grasps = sample_antipodal(mesh_obj, AntipodalConfig(n_grasps=8, batch=200), seed=1)
    again = sample_antipodal(robot_obj, AntipodalConfig(n_grasps=8, batch=200), seed=1)
    assert np.allclose(again.centers, grasps.centers, atol=1e-9)
    assert np.array_equal(_pf(robot_obj, grasps), _pf(mesh_obj, grasps))
    # the digest covers the robot file and its mesh
    assert robot_obj.source_sha256 != mesh_obj.source_sha256


def test_robot_geometry_lands_in_the_object_frame(bunny_dir):
    """URDF: the root link's frame, through the joint at zero; MJCF: the body's frame."""
    (bunny_dir / "frames.urdf").write_text(URDF_BUNNY.format(s=BUNNY_SCALE))
    raw = trimesh.load(bunny_dir / "bunny.stl", force="mesh", process=False)
    geom = load_urdf(bunny_dir / "frames.urdf")
    joint = trimesh.transformations.compose_matrix(angles=[0.4, -1.1, 2.0], translate=[0.3, -0.2, 0.1])
    visual = trimesh.transformations.compose_matrix(angles=[0.3, 0.2, 0.1], translate=[0.01, 0.02, -0.03])
    expected = trimesh.transform_points(np.asarray(raw.vertices) * BUNNY_SCALE, joint @ visual)
    assert np.abs(geom.mesh.vertices - expected).max() < 1e-12
    assert geom.files == (bunny_dir / "bunny.stl",)
    assert geom.declared_mass.mass == 0.25 and geom.declared_mass.density is None
    (bunny_dir / "frames.xml").write_text(MJCF_BUNNY.format(s=BUNNY_SCALE))
    mj = load_mjcf(bunny_dir / "frames.xml")
    # the geom's pose in its body (MuJoCo's euler is intrinsic x-y-z, in degrees here)
    local = trimesh.transformations.euler_matrix(*np.radians([10, 5, -15]), axes="rxyz")
    local[:3, 3] = [0.01, 0.02, 0.03]
    expected = trimesh.transform_points(np.asarray(raw.vertices) * BUNNY_SCALE, local)
    assert np.abs(mj.mesh.vertices - expected).max() < 1e-12
    assert mj.files == (bunny_dir / "bunny.stl",)


def test_visual_or_collision_geometry(bunny_dir):
    (bunny_dir / "kinds.urdf").write_text(URDF_BUNNY.format(s=BUNNY_SCALE))
    collision = prepare_file(bunny_dir / "kinds.urdf", config=PrepareConfig(geometry="collision", sdf=CONFIG.sdf))
    assert np.allclose(collision.extents, [0.07, 0.1, 0.14], atol=1e-9)
    assert collision.mass.mass == pytest.approx(0.25)                      # the URDF's, whatever the geometry
    assert collision.mass.density == pytest.approx(0.25 / (0.07 * 0.1 * 0.14))
    (bunny_dir / "kinds.xml").write_text(MJCF_BUNNY.format(s=BUNNY_SCALE))
    mj = prepare_file(bunny_dir / "kinds.xml", config=PrepareConfig(geometry="collision", sdf=CONFIG.sdf))
    assert np.allclose(mj.extents, [0.07, 0.1, 0.14], atol=1e-9)
    # a file without the chosen kind uses the other, and says so
    only = bunny_dir / "only_collision.urdf"
    only.write_text('<robot name="b"><link name="a"><collision><geometry><box size="0.02 0.03 0.04"/>'
                    '</geometry></collision></link></robot>')
    loaded = load_object(only)
    assert np.allclose(loaded.mesh.extents, [0.02, 0.03, 0.04])
    assert loaded.notes == ("the URDF has no visual geometry; its collision geometry is used",)


def test_urdf_primitives_and_several_pieces_per_link(tmp_path):
    urdf = tmp_path / "prims.urdf"
    urdf.write_text("""<robot name="p">
      <link name="a">
        <visual><origin xyz="0 0 0"/><geometry><box size="0.04 0.05 0.06"/></geometry></visual>
        <visual><origin xyz="0.1 0 0"/><geometry><cylinder radius="0.02" length="0.08"/></geometry></visual>
        <visual><origin xyz="0 0.1 0"/><geometry><sphere radius="0.025"/></geometry></visual>
      </link>
    </robot>""")
    geom = load_urdf(urdf)
    assert geom.pieces == 3
    obj = prepare_file(urdf, config=CONFIG)
    n = 64
    cylinder = 0.5 * n * 0.02 ** 2 * np.sin(2 * np.pi / n) * 0.08            # the 64-sided prism
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.025).volume
    assert obj.watertight and obj.mass.method == "mesh"
    assert obj.mass.volume == pytest.approx(0.04 * 0.05 * 0.06 + cylinder + sphere, rel=1e-9)
    assert sphere == pytest.approx(4 / 3 * np.pi * 0.025 ** 3, rel=2.5e-3)


def test_mjcf_primitives(tmp_path):
    xml = tmp_path / "prims.xml"
    xml.write_text("""<mujoco><worldbody><body name="b" pos="1 2 3">
      <geom type="box" size="0.02 0.025 0.03"/>
      <geom type="capsule" fromto="0.1 0 0 0.1 0 0.06" size="0.01"/>
      <geom type="ellipsoid" size="0.01 0.02 0.03" pos="0 0.1 0"/>
    </body></worldbody></mujoco>""")
    geom = load_mjcf(xml, geometry="collision")
    assert geom.pieces == 3
    parts = geom.mesh.split(only_watertight=False)
    boxes = sorted(np.round(p.extents, 9).tolist() for p in parts)
    assert [0.02, 0.04, 0.06] in [sorted(b) for b in boxes]                  # the ellipsoid's radii, doubled
    assert [0.02, 0.02, 0.08] in [sorted(b) for b in boxes]                  # capsule: 60 mm between the caps
    assert [0.04, 0.05, 0.06] in [sorted(b) for b in boxes]
    # in the body's frame, not the world's
    assert np.abs(geom.mesh.bounds).max() < 0.2


@pytest.mark.parametrize("urdf, bundled_scale, mesh", [
    ("duck_vhacd.urdf", 0.05, "duck.obj"),
    ("random_urdfs/000/000.urdf", 0.015, "random_urdfs/000/000.obj"),
])
def test_bundled_pybullet_urdfs_load_with_their_scale(urdf, bundled_scale, mesh):
    from_urdf = prepare_file(pybullet_data_path() / urdf, config=CONFIG)
    from_mesh = prepare_file(pybullet_data_path() / mesh, config=PrepareConfig(scale=bundled_scale, sdf=CONFIG.sdf))
    assert np.allclose(from_urdf.extents, from_mesh.extents, atol=1e-9)
    assert from_urdf.mass.volume == pytest.approx(from_mesh.mass.volume, rel=1e-9)
    # pybullet's URDFs give a mass, which is the object's; the bare mesh has the default density
    declared = sum(float(m.get("value")) for m in ET.parse(pybullet_data_path() / urdf).iter("mass"))
    assert from_urdf.mass.mass == pytest.approx(declared) and from_urdf.mass.mass_from == "file"
    assert from_mesh.mass.density == 1000.0 and from_mesh.mass.mass_from == "default"


def test_cube_small_urdf_is_a_50_mm_cube():
    visual = prepare_file(pybullet_data_path() / "cube_small.urdf", config=CONFIG)
    collision = prepare_file(pybullet_data_path() / "cube_small.urdf",
                             config=PrepareConfig(geometry="collision", sdf=CONFIG.sdf))
    for obj in (visual, collision):
        assert np.allclose(obj.extents, 0.05, atol=1e-6) and obj.mass.volume == pytest.approx(0.125e-3, rel=1e-6)
        assert obj.mass.mass == pytest.approx(0.1) and obj.mass.density == pytest.approx(800.0)   # its <inertial>


MJCF_WEIGHTS = {
    "density.xml": ("<geom type='box' size='0.03 0.02 0.015' density='500'/>", 500.0, "file"),
    "masses.xml": ("<geom type='box' size='0.03 0.02 0.015' mass='0.2'/><geom type='box' size='0.01 0.01 0.01' "
                   "pos='0 0 0.025' density='2000'/>", (0.2 + 8e-6 * 2000) / 80e-6, "file"),
    "inertial.xml": ("<inertial pos='0 0 0' mass='0.3' diaginertia='1 1 1'/><geom type='box' size='0.03 0.02 "
                     "0.015' density='500'/>", 0.3 / 72e-6, "file"),
    "plain.xml": ("<geom type='box' size='0.03 0.02 0.015'/>", 1000.0, "default"),
}


@pytest.mark.parametrize("name", sorted(MJCF_WEIGHTS))
def test_an_mjcf_density_or_mass_is_the_objects(tmp_path, name):
    body, density, source = MJCF_WEIGHTS[name]
    path = tmp_path / name
    path.write_text(f"<mujoco><worldbody><body name='b'>{body}</body></worldbody></mujoco>")
    obj = prepare_file(path, config=CONFIG)
    assert obj.mass.density == pytest.approx(density, rel=1e-6) and obj.mass.mass_from == source
    assert obj.mass.mass == pytest.approx(density * obj.mass.volume, rel=1e-9)
    assert (source == "file") == any("a uniform solid" in n for n in obj.notes)


def test_a_given_mass_or_density_wins_over_the_file(tmp_path):
    path = tmp_path / "dense.xml"
    path.write_text("<mujoco><worldbody><body><geom type='box' size='0.03 0.02 0.015' density='500'/></body>"
                    "</worldbody></mujoco>")
    assert prepare_file(path, config=dataclasses.replace(CONFIG, given_mass=0.09)).mass.mass == pytest.approx(0.09)
    given = prepare_file(path, config=dataclasses.replace(CONFIG, given_density=700.0)).mass
    assert given.density == 700.0 and given.mass_from == "given"
    assert prepare_file(path, config=dataclasses.replace(CONFIG, density=2000.0)).mass.density == 500.0


def test_mjcf_geometry_loads_without_its_missing_textures(tmp_path):
    trimesh.creation.box((0.06, 0.04, 0.03)).export(tmp_path / "block.stl")
    path = tmp_path / "textured.xml"
    path.write_text("<mujoco><asset><texture name='t' type='2d' file='gone.png'/><material name='m' texture='t'/>"
                    "<mesh name='block' file='block.stl'/></asset><worldbody><body><geom type='mesh' mesh='block' "
                    "material='m'/></body></worldbody></mujoco>")
    obj = prepare_file(path, config=CONFIG)
    assert np.allclose(sorted(obj.extents), [0.03, 0.04, 0.06], atol=1e-6)
    assert any("1 texture(s) not read" in n for n in obj.notes)


BAD_ROBOT_FILES = {
    "missing_mesh.urdf": ('<robot name="r"><link name="a"><visual><geometry><mesh filename="gone.obj"/>'
                          '</geometry></visual></link></robot>', "link 'a' visual 1: mesh 'gone.obj' not found"),
    "no_links.urdf": ('<robot name="r"/>', "no <link> in the URDF"),
    "two_roots.urdf": ('<robot name="r"><link name="a"/><link name="b"/></robot>', "expected one root link, found 2"),
    "no_geometry.urdf": ('<robot name="r"><link name="a"/></robot>', "no geometry"),
    "bad_box.urdf": ('<robot name="r"><link name="a"><visual><geometry><box size="0.1 -0.1 0.1"/></geometry>'
                     '</visual></link></robot>', "box size must be three positive lengths"),
    "bad_scale.urdf": ('<robot name="r"><link name="a"><visual><geometry><mesh filename="m.stl" scale="0 0 0"/>'
                       '</geometry></visual></link></robot>', "mesh scale must be positive"),
    "words.urdf": ('<robot name="r"><link name="a"><visual><origin xyz="a b c"/><geometry><box size="1 1 1"/>'
                   '</geometry></visual></link></robot>', "is not a list of numbers"),
    "no_geoms.xml": ("<mujoco><worldbody><body name='b'/></worldbody></mujoco>", "no geoms in the MJCF model"),
    "only_plane.xml": ("<mujoco><worldbody><geom type='plane' size='1 1 1'/></worldbody></mujoco>",
                       "no graspable geoms in the MJCF model (1 planes"),
    "missing_mesh.xml": ("<mujoco><asset><mesh name='m' file='gone.stl'/></asset><worldbody>"
                         "<geom type='mesh' mesh='m'/></worldbody></mujoco>", "MuJoCo cannot load this MJCF file"),
    "broken.xml": ("<mujoco><worldbody>", "MuJoCo cannot load this MJCF file"),
}


@pytest.mark.parametrize("name", sorted(BAD_ROBOT_FILES))
def test_bad_robot_files_give_one_clear_line(tmp_path, name):
    text, expected = BAD_ROBOT_FILES[name]
    path = tmp_path / name
    path.write_text(text)
    trimesh.creation.box((0.04, 0.05, 0.06)).export(tmp_path / "m.stl")
    with pytest.raises(MeshError) as info:
        prepare_file(path, config=CONFIG)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert expected in message
