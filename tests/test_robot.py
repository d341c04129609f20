import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

import armadapt as aa
from armadapt.errors import RobotError
from armadapt.robot import default_package_dirs, resolve_path


def _urdf_limits(urdf_ref, names):
    root = ET.parse(resolve_path(urdf_ref, default_package_dirs())).getroot()
    out = {}
    for joint in root.iter("joint"):
        if joint.get("name") in names:
            lim = joint.find("limit")
            out[joint.get("name")] = (float(lim.get("lower")), float(lim.get("upper")), float(lim.get("velocity")))
    return out


def test_panda_joints_limits_and_locked_fingers(panda):
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert panda.nq == 7
    limits = _urdf_limits("package://example-robot-data/robots/panda_description/urdf/panda.urdf",
                          panda.joint_names)
    for i, name in enumerate(panda.joint_names):
        lo, hi, vel = limits[name]
        assert panda.lower[i] == lo and panda.upper[i] == hi and panda.velocity_limit[i] == vel
    assert np.array_equal(panda.acceleration_limit, [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
    # fingers locked at 0.04: compare a finger frame with the full model at the same pose
    full = pin.buildModelFromUrdf(str(resolve_path(
        "package://example-robot-data/robots/panda_description/urdf/panda.urdf", default_package_dirs())))
    data = full.createData()
    q_full = pin.neutral(full)
    q_full[:7] = panda.home
    q_full[7:] = 0.04
    pin.framesForwardKinematics(full, data, q_full)
    expected = data.oMf[full.getFrameId("panda_leftfinger")].translation
    assert np.allclose(panda.frame_placement(panda.home, "panda_leftfinger")[:3, 3], expected, atol=1e-12)
    assert panda.within_limits(panda.home)
    assert "panda_leftfinger" in panda.body_names and len(panda.body_names) == 11


def test_every_mesh_part_is_inside_the_capsules(robots):
    for robot in robots.values():
        for report in robot.enclosure:
            assert report.max_outside <= 1e-9, (robot.name, report)
            assert report.volume_ratio > 1.0 and report.mean_gap >= 0.0


def test_continuous_joints_become_limited_revolute_joints():
    robot = aa.Robot.from_urdf("package://example-robot-data/robots/kinova_description/robots/kinova.urdf")
    assert robot.nq == robot.model.nv  # one coordinate per joint
    i = robot.joint_names.index("j2s6s200_joint_1")
    assert robot.lower[i] == pytest.approx(-2 * np.pi) and robot.upper[i] == pytest.approx(2 * np.pi)


def test_joints_and_lock_options():
    urdf = "package://example-robot-data/robots/panda_description/urdf/panda.urdf"
    robot = aa.Robot.from_urdf(urdf, joints=["panda_joint1", "panda_joint2"], lock={"panda_joint4": -1.0})
    assert robot.joint_names == ("panda_joint1", "panda_joint2")
    everything = aa.Robot.from_urdf(urdf)
    assert everything.nq == 9  # fingers included when nothing is locked
    with pytest.raises(RobotError, match="unknown joint 'nope'"):
        aa.Robot.from_urdf(urdf, joints=["nope"])
    with pytest.raises(RobotError, match="both controlled and locked"):
        aa.Robot.from_urdf(urdf, joints=["panda_joint1"], lock={"panda_joint1": 0.0})


def test_self_clearance(panda):
    d, pair = panda.self_clearance(panda.home)
    assert d > 0 and pair is not None
    names = panda.capsule_clearance.body_names
    assert all(frozenset((names[i], names[j])) != frozenset(("panda_hand", "panda_link7"))
               for i, j in panda.self_pairs)
    folded = panda.home.copy()
    folded[3] = panda.lower[3]
    folded[5] = panda.upper[5]
    assert panda.self_clearance(folded)[0] < d


def test_a_urdf_loads_by_name_as_from_urdf_does(tmp_path):
    """Robot.load takes a URDF too (what teach --robot and a scene's robot pass on): an
    arm we ship no robot file for."""
    url = "package://example-robot-data/robots/ur_description/urdf/ur10_robot.urdf"
    loaded, built = aa.Robot.load(url), aa.Robot.from_urdf(url)
    assert loaded.joint_names == built.joint_names and len(loaded.joint_names) == 6
    assert np.array_equal(loaded.upper, built.upper) and np.array_equal(loaded.jerk_limit, built.jerk_limit)
    assert aa.Robot.load(url, collision="mesh").collision == "mesh"
    with pytest.raises(RobotError, match="URDF file not found"):
        aa.Robot.load(str(tmp_path / "missing.urdf"))


def test_bad_robot_files(tmp_path):
    with pytest.raises(RobotError, match="unknown robot 'robby'.*or a URDF"):
        aa.Robot.load("robby")
    with pytest.raises(RobotError, match="URDF file not found"):
        aa.Robot.from_urdf(tmp_path / "missing.urdf")
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(RobotError, match="not valid XML"):
        aa.Robot.from_urdf(broken)
    toml = tmp_path / "r.toml"
    toml.write_text("urdf = 'x.urdf'\nbogus = 1\n")
    with pytest.raises(RobotError, match="unknown key 'bogus'"):
        aa.Robot.load(str(toml))
    toml.write_text("urdf = [1\n")
    with pytest.raises(RobotError, match="not valid TOML"):
        aa.Robot.load(str(toml))
    toml.write_text("urdf = 'package://nowhere/robot.urdf'\n")
    with pytest.raises(RobotError, match="not found in the package folders"):
        aa.Robot.load(str(toml))
    with pytest.raises(RobotError, match="collision must be one of"):
        aa.Robot.load("panda", collision="voxels")


def test_limit_overrides_and_errors(tmp_path):
    urdf = "package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
    robot = aa.Robot.from_urdf(urdf, limits={"velocity": {"elbow_joint": 1.0}, "acceleration": 5.0})
    assert robot.velocity_limit[robot.joint_names.index("elbow_joint")] == 1.0
    assert np.all(robot.acceleration_limit == 5.0)
    with pytest.raises(RobotError, match="limits.velocity: unknown joint 'x'"):
        aa.Robot.from_urdf(urdf, limits={"velocity": {"x": 1.0}})
    with pytest.raises(RobotError, match="needs 6 values"):
        aa.Robot.from_urdf(urdf, limits={"lower": [0.0, 1.0]})
    with pytest.raises(RobotError, match="positive velocity"):
        aa.Robot.from_urdf(urdf, limits={"velocity": 0.0})
    with pytest.raises(RobotError, match="tool frame 'nope'"):
        aa.Robot.from_urdf(urdf, tool_frame="nope")


def test_shipped_robots(robots):
    assert robots["ur5"].nq == 6 and robots["xarm7"].nq == 7
    for robot in robots.values():
        assert robot.within_limits(robot.home)
        assert np.all(robot.displacement_bound >= 0)
        assert robot.tool_position(robot.home).shape == (3,)


def test_displacement_bound_holds_for_joint_steps(robots):
    rng = np.random.default_rng(7)
    for robot in robots.values():
        cc = robot.capsule_clearance
        for _ in range(50):
            q = rng.uniform(robot.lower, robot.upper)
            dq = rng.normal(0, 0.3, robot.nq)
            a0, b0 = cc.world_segments(q)
            a1, b1 = cc.world_segments(q + dq)
            moved = np.maximum(np.linalg.norm(a1 - a0, axis=1), np.linalg.norm(b1 - b0, axis=1))
            body = np.repeat(np.arange(cc.n_bodies), np.diff(cc.body_start))
            bound = robot.displacement_bound @ np.abs(dq)
            assert np.all(moved <= bound[body] + 1e-12)


def test_a_robot_description_string_loads_like_its_file():
    """A ROS ``robot_description`` (the URDF's XML text) instead of a path."""
    from armadapt.robot import default_package_dirs, resolve_path

    url = "package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
    text = resolve_path(url, default_package_dirs()).read_text()
    from_text, from_file = aa.Robot.from_urdf(text), aa.Robot.from_urdf(url)
    assert from_text.name == "ur5" and from_text.joint_names == from_file.joint_names
    assert from_text.tool_position(from_file.home) == pytest.approx(from_file.tool_position(from_file.home))
    import pickle

    assert pickle.loads(pickle.dumps(from_text)).joint_names == from_text.joint_names  # a worker rebuilds it
    with pytest.raises(RobotError, match="robot_description.*not valid XML"):
        aa.Robot.from_urdf("<robot name='x'><link name='a'></robot>")


def test_a_continuous_joint_with_placeholder_limits_is_a_full_turn_each_way(tmp_path):
    """``<limit lower="0" upper="0">`` on a continuous joint is no range: +-2 pi."""
    from armadapt.robot import default_package_dirs, resolve_path

    url = "package://example-robot-data/robots/kinova_description/robots/kinova.urdf"
    text = resolve_path(url, default_package_dirs()).read_text()
    marked = text.replace('<joint name="j2s6s200_joint_1" type="continuous">',
                          '<joint name="j2s6s200_joint_1" type="continuous"><limit lower="0" upper="0" effort="1" '
                          'velocity="1"/>', 1)
    assert marked != text
    robot = aa.Robot.from_urdf(marked)
    i = robot.joint_names.index("j2s6s200_joint_1")
    assert robot.lower[i] == pytest.approx(-2 * np.pi) and robot.upper[i] == pytest.approx(2 * np.pi)


@pytest.mark.parametrize("urdf, joints", [
    ("package://example-robot-data/robots/baxter_description/urdf/baxter.urdf",
     ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2"]),
    ("package://example-robot-data/robots/panda_description/urdf/panda.urdf",
     [f"panda_joint{k}" for k in range(1, 8)]),
])
def test_the_default_tool_frame_is_on_the_controlled_chain(urdf, joints):
    """Not the model's last frame (a sonar ring on Baxter): the last frame the last
    controlled joint carries."""
    robot = aa.Robot.from_urdf(urdf, joints=joints)
    frame = robot.model.frames[robot.model.getFrameId(robot.tool_frame)]
    assert frame.parentJoint == robot.model.njoints - 1
    assert "sonar" not in robot.tool_frame


ERD = "package://example-robot-data/robots/"


@pytest.mark.parametrize("urdf", [ERD + "kinova_description/robots/kinova.urdf",
                                  ERD + "ur_description/urdf/ur10_robot.urdf",
                                  ERD + "z1_description/urdf/z1.urdf", ERD + "so_arm_description/urdf/so101.urdf"])
def test_the_default_home_is_inside_the_limits_and_free_of_self_collision(urdf):
    """Arms loaded from their URDF alone (no home given): the default home keeps 5 % of
    each bounded joint's range from its limits and 5 mm between every self-collision
    pair (checked with Coal). Z1, whose gripper joint and link share a name, loads."""
    from armadapt.robot import HOME_INSET, HOME_SELF_CLEARANCE

    robot = aa.Robot.from_urdf(urdf)
    span = robot.upper - robot.lower
    bounded = np.isfinite(span)
    assert np.all(robot.home[bounded] >= robot.lower[bounded] + HOME_INSET * span[bounded] - 1e-12)
    assert np.all(robot.home[bounded] <= robot.upper[bounded] - HOME_INSET * span[bounded] + 1e-12)
    assert robot.self_clearance(robot.home)[0] >= HOME_SELF_CLEARANCE


def test_a_colliding_neutral_pose_is_searched_away_from(panda, caplog):
    """From a pose that folds the panda into itself, the coordinate search reaches a
    pose that keeps every pair apart, near the start; a robot whose pairs cannot be
    separated keeps its start (and logs why)."""
    from armadapt.robot import HOME_SELF_CLEARANCE

    folded = np.clip(np.array([0.0, 1.5, 0.0, -0.3, 0.0, 0.2, 0.0]), panda.lower, panda.upper)
    assert panda.self_clearance(folded)[0] < 0.0
    home = panda._free_home(folded)
    assert panda.self_clearance(home)[0] >= HOME_SELF_CLEARANCE
    assert np.abs(home - folded).max() < 1.5  # near the start, not a random pose
    with caplog.at_level("WARNING", logger="armadapt.robot"):
        baxter = aa.Robot.from_urdf(ERD + "baxter_description/urdf/baxter.urdf")  # fingers that touch when closed
    assert "no self-collision-free default home" in caplog.text and "give home=" in caplog.text
    assert baxter.self_clearance(baxter.home)[0] < 0.0
