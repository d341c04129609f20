import coal
import numpy as np
import pytest

import armadapt as aa
from armadapt.errors import InputError
from armadapt.robot import capsule_shape

ROBOTS = ["panda", "ur5", "xarm7"]


def spheres_near_arm(robot, q, n, rng, spread=0.25):
    """Sphere centres scattered around random capsule end points of the arm at q."""
    a, b = robot.capsule_clearance.world_segments(q)
    anchors = np.vstack([a, b])[rng.integers(0, 2 * len(a), n)]
    return anchors + rng.normal(0, spread, (n, 3)), rng.uniform(0.02, 0.15, n)


def coal_capsule_sphere(cc, a, b, p, centre, radius) -> float:
    """Coal's signed distance (m) between capsule ``p`` of ``cc`` (world end points
    ``a[p]``, ``b[p]``) and a sphere."""
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    req.enable_signed_distance = True
    shape, tf = capsule_shape(a[p], b[p], cc.capsules[p].radius)
    return coal.distance(shape, tf, coal.Sphere(radius), coal.Transform3s(np.eye(3), centre), req, res)


@pytest.mark.parametrize("name", ROBOTS)
def test_capsule_kernel_matches_coal(robots, name):
    robot = robots[name]
    rng = np.random.default_rng(1)
    cc = robot.capsule_clearance
    for _ in range(5):
        q = rng.uniform(robot.lower, robot.upper)
        centres, radii = spheres_near_arm(robot, q, 30, rng)
        got = robot.clearance(q, centres, radii).distance
        a, b = cc.world_segments(q)
        for body in range(cc.n_bodies):
            for s in range(len(radii)):
                best = min(coal_capsule_sphere(cc, a, b, p, centres[s], radii[s])
                           for p in range(cc.body_start[body], cc.body_start[body + 1]))
                assert got[body, s] == pytest.approx(best, abs=1e-9)


@pytest.mark.parametrize("name", ROBOTS)
def test_separation_along_configurations_matches_coal(robots, name):
    """The control loop's lean separations (the plan ahead, the rest of a path against
    the person) are Coal's smallest capsule-sphere distance of each configuration, and
    the separation the smallest of them."""
    robot = robots[name]
    rng = np.random.default_rng(4)
    cc = robot.capsule_clearance
    for _ in range(4):
        qs = rng.uniform(robot.lower, robot.upper, (6, robot.nq))
        centres, radii = spheres_near_arm(robot, qs[-1], 3, rng, spread=0.4)  # near the last one
        each = []
        for q in qs:
            a, b = cc.world_segments(q)
            each.append(min(coal_capsule_sphere(cc, a, b, p, centres[s], radii[s])
                            for p in range(len(a)) for s in range(len(radii))))
        assert cc.separations(qs, centres, radii) == pytest.approx(each, abs=1e-9)
        assert cc.separation(qs, centres, radii) == pytest.approx(min(each), abs=1e-9)


@pytest.mark.parametrize("name", ROBOTS)
def test_the_monitors_look_ahead_finds_the_first_nearer_configuration(robots, name):
    """``first_nearer`` (the speed-and-separation look-ahead) is the first configuration
    whose separation is below both the threshold and the separation now, by brute force
    over every configuration; the lever-arm bound it uses to skip configurations never
    changes the answer (paths from a configuration, small and large steps, spheres near
    and far)."""
    robot = robots[name]
    rng = np.random.default_rng(7)
    cc = robot.capsule_clearance
    lever = np.ascontiguousarray(robot.displacement_bound.max(axis=0))
    for _ in range(40):
        q_now = rng.uniform(robot.lower, robot.upper)
        step = rng.choice([0.01, 0.05, 0.3])
        qs = np.ascontiguousarray(q_now + np.cumsum(rng.normal(0.0, step, (8, robot.nq)), axis=0))
        centres, radii = spheres_near_arm(robot, qs[rng.integers(8)], 2, rng, spread=rng.choice([0.1, 0.4]))
        centres, radii = np.ascontiguousarray(centres), np.ascontiguousarray(radii)
        now = cc.separation(q_now, centres, radii)
        threshold = float(rng.uniform(0.0, 0.4))
        each = cc.separations(qs, centres, radii)
        assert np.all(each >= now - np.abs(qs - q_now) @ lever - 1e-12)  # the bound it skips by
        nearer = np.flatnonzero((each < threshold) & (each < now))
        expected = int(nearer[0]) if len(nearer) else -1
        assert cc.first_nearer(qs, np.ascontiguousarray(q_now), lever, now, threshold, centres, radii) == expected


@pytest.mark.parametrize("name", ROBOTS)
def test_masked_separation_matches_coal_body_by_body(robots, name):
    """The start ranking's lean separation: per configuration, the smallest of Coal's
    distances between the bodies its group asks for and that group's spheres (inf when it
    asks for none)."""
    robot = robots[name]
    rng = np.random.default_rng(6)
    cc = robot.capsule_clearance
    body_of = cc.primitive_body
    qs = rng.uniform(robot.lower, robot.upper, (8, robot.nq))
    group = rng.integers(0, 3, len(qs))
    spheres = [spheres_near_arm(robot, qs[k], 4, rng, spread=0.4) for k in range(3)]
    centres, radii = np.array([c for c, _ in spheres]), np.array([r for _, r in spheres])
    bodies = rng.random((3, cc.n_bodies)) < 0.5
    bodies[2] = False
    got = cc.masked_separation(qs, group, centres, radii, bodies)
    for k, q in enumerate(qs):
        g = group[k]
        a, b = cc.world_segments(q)
        want = min((coal_capsule_sphere(cc, a, b, p, centres[g, s], radii[g, s])
                    for p in range(len(a)) if bodies[g, body_of[p]] for s in range(radii.shape[1])),
                   default=np.inf)
        assert got[k] == pytest.approx(want, abs=1e-9)


def _one_capsule_robot(tmp_path):
    """A 1-joint arm whose link is one capsule: radius 0.1, axis along z from 0 to 0.5."""
    urdf = tmp_path / "stick.urdf"
    urdf.write_text("""<robot name="stick">
  <link name="base"/>
  <link name="stick">
    <collision><origin xyz="0 0 0.25"/><geometry><cylinder radius="0.1" length="0.5"/></geometry></collision>
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="0.1"/></geometry></collision>
    <collision><origin xyz="0 0 0.5"/><geometry><sphere radius="0.1"/></geometry></collision>
  </link>
  <joint name="hinge" type="revolute"><parent link="base"/><child link="stick"/>
    <axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>""")
    return aa.Robot.from_urdf(urdf, capsules=urdf)


def test_closed_form_sphere_capsule_distances(tmp_path):
    robot = _one_capsule_robot(tmp_path)
    # the cylinder + end spheres became one capsule; its radius grows by < 0.5 mm to hold the
    # polytopes circumscribing the round "mesh" primitives
    assert len(robot.capsules) == 1 and 0.1 <= robot.capsules[0].radius < 0.1005
    r = robot.capsules[0].radius - 0.1
    q = np.zeros(1)
    centres = np.array([[0.5, 0.0, 0.25],   # beside the middle: 0.5 - 0.1 - 0.2
                        [0.0, 0.0, 0.9],    # beyond the top cap: 0.4 - 0.1 - 0.2
                        [0.3, 0.0, 0.25],   # touching: 0.3 - 0.1 - 0.2 = 0
                        [0.15, 0.0, 0.1],   # penetrating: 0.15 - 0.3
                        [0.0, 0.0, 0.3]])   # centre on the axis: -0.3
    c = robot.clearance(q, centres, 0.2, jacobian=True)
    assert np.allclose(c.distance[0], np.array([0.2, 0.1, 0.0, -0.15, -0.3]) - r, atol=1e-12)
    # turning about +x by theta moves the stick's point at height z by -z theta along y:
    # a sphere on +y gets farther at 0.25 m/rad, one on -y closer
    d = robot.clearance(np.array([0.0]), [[0.0, 0.5, 0.25], [0.0, -0.5, 0.25]], 0.0, jacobian=True)
    assert d.jacobian[0, :, 0] == pytest.approx([0.25, -0.25], abs=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_jacobians_match_central_differences(robots, name):
    robot = robots[name]
    rng = np.random.default_rng(2)
    h = 1e-6
    checked = 0
    for _ in range(8):
        q = rng.uniform(robot.lower + 0.01, robot.upper - 0.01)
        centres, radii = spheres_near_arm(robot, q, 20, rng)
        c = robot.clearance(q, centres, radii, jacobian=True)
        fd = np.empty_like(c.jacobian)
        for i in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[i] = h
            fd[..., i] = (robot.clearance(q + dq, centres, radii).distance
                          - robot.clearance(q - dq, centres, radii).distance) / (2 * h)
        # unique witness: the sphere centre is off the segment and one capsule is clearly nearest
        unique = _unique_witness(robot, q, centres, radii)
        for body, s in zip(*np.nonzero(unique)):
            scale = max(np.abs(fd[body, s]).max(), 1e-3)
            assert np.abs(c.jacobian[body, s] - fd[body, s]).max() / scale < 1e-4
            checked += 1
    assert checked > 100


def _unique_witness(robot, q, centres, radii):
    cc = robot.capsule_clearance
    a, b = cc.world_segments(q)
    ok = np.zeros((cc.n_bodies, len(centres)), dtype=bool)
    for body in range(cc.n_bodies):
        prims = range(cc.body_start[body], cc.body_start[body + 1])
        for s, p in enumerate(centres):
            d = []
            for k in prims:
                ab = b[k] - a[k]
                t = np.clip((p - a[k]) @ ab / max(ab @ ab, 1e-24), 0, 1)
                d.append(np.linalg.norm(p - a[k] - t * ab) - cc.capsules[k].radius)
            d = np.sort(d)
            gap = d[1] - d[0] if len(d) > 1 else np.inf
            ok[body, s] = gap > 1e-4 and d[0] + cc.capsules[prims[0]].radius > 1e-4
    return ok


@pytest.mark.parametrize("name", ROBOTS)
def test_mesh_jacobians_match_central_differences(robots, name):
    robot = robots[name].with_collision("mesh")
    rng = np.random.default_rng(3)
    q = rng.uniform(robot.lower + 0.01, robot.upper - 0.01)
    centres, radii = spheres_near_arm(robot, q, 6, rng, spread=0.4)
    c = robot.clearance(q, centres, radii, jacobian=True)
    h = 1e-6
    fd = np.empty_like(c.jacobian)
    for i in range(robot.nq):
        dq = np.zeros(robot.nq)
        dq[i] = h
        fd[..., i] = (robot.clearance(q + dq, centres, radii).distance
                      - robot.clearance(q - dq, centres, radii).distance) / (2 * h)
    apart = c.distance > 0.01
    assert apart.sum() > 10
    err = np.abs(c.jacobian - fd).max(axis=-1)[apart] / np.maximum(np.abs(fd).max(axis=-1)[apart], 1e-3)
    assert np.median(err) < 1e-4
    assert np.mean(err < 1e-3) > 0.9  # mesh witness points can jump between faces


@pytest.mark.parametrize("name", ROBOTS)
def test_capsules_are_conservative_against_meshes(robots, name):
    """Over 1000 random configurations and spheres: min capsule distance <= min mesh distance + 1 mm."""
    robot = robots[name]
    mesh = robot.with_collision("mesh")
    rng = np.random.default_rng(4)
    q = rng.uniform(robot.lower, robot.upper, (1000, robot.nq))
    centres = np.empty((1000, 1, 3))
    radii = rng.uniform(0.0, 0.1, (1000, 1))
    for k in range(1000):
        centres[k], _ = spheres_near_arm(robot, q[k], 1, rng, spread=0.15)
    caps = robot.clearance_batch(q, centres, radii).per_configuration()
    meshes = mesh.clearance_batch(q, centres, radii).per_configuration()
    assert np.all(caps <= meshes + 1e-3)
    assert np.mean(meshes < 0.05) > 0.2  # the spheres really came close to the arm


def test_activation_skips_far_pairs_with_a_lower_bound(panda):
    rng = np.random.default_rng(5)
    q = rng.uniform(panda.lower, panda.upper, (10, 7))
    centres = rng.uniform(-1.5, 1.5, (10, 40, 3))
    full = panda.clearance_batch(q, centres, 0.05, jacobian=True)
    cut = panda.clearance_batch(q, centres, 0.05, jacobian=True, activation=0.2)
    assert np.all(full.active)
    assert 0 < cut.active.mean() < 1
    assert np.allclose(cut.distance[cut.active], full.distance[cut.active])
    assert np.all(cut.distance[~cut.active] > 0.2) and np.all(cut.distance <= full.distance + 1e-12)
    assert np.allclose(cut.jacobian[cut.active], full.jacobian[cut.active])
    assert np.all(cut.jacobian[~cut.active] == 0)
    single = panda.clearance(q[3], centres[3], 0.05, jacobian=True)
    assert np.array_equal(single.distance, full.distance[3]) and np.array_equal(single.jacobian, full.jacobian[3])
    assert single.min == pytest.approx(full.distance[3].min())


def test_bad_spheres_are_input_errors(panda):
    with pytest.raises(InputError):
        panda.clearance(panda.home, np.zeros((3, 2)), 0.1)
    with pytest.raises(InputError):
        panda.clearance(panda.home, np.zeros((3, 3)), [0.1, 0.2])
    with pytest.raises(InputError):
        panda.clearance(panda.home, np.full((1, 3), np.nan), 0.1)
    with pytest.raises(aa.ArmadaptError):
        panda.clearance(np.zeros(3), np.zeros((1, 3)), 0.1)
