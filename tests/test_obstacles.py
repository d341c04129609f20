"""Static obstacles of the cell: exact distances, rows that match finite differences,
deformations that go around a box they would otherwise go through, a temporal stop
before one, and scene files that declare them."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.adapt.spatial import SpatialDeformer
from armadapt.adapt.temporal import TemporalScaler
from armadapt.errors import ArmadaptError
from armadapt.obstacle import Obstacle, shape_sdf
from armadapt.prediction import Prediction
from armadapt.scene import Scene

point = st.lists(st.floats(-0.8, 0.8, allow_nan=False), min_size=3, max_size=3)
SHAPES = {
    "box": Obstacle.box((0.4, 0.2, 0.1), [0.3, 0.0, 0.2], [0.3, 0.2, 0.5]),
    "cylinder": Obstacle.cylinder(0.1, 0.5, [0.1, 0.3, 0.3], [0.5, 0.0, 0.0]),
    "sphere": Obstacle.sphere(0.12, [0.2, 0.1, 0.4]),
    "plane": Obstacle.plane([0.0, 0.0, 0.05], [0.0, 0.3, 1.0]),
    "capsule": Obstacle.capsule_between([0.1, -0.2, 0.3], [0.3, 0.4, 0.1], 0.09),
}


def _dense(obstacle, a, b, radius, n=4001):
    t = np.linspace(0.0, 1.0, n)[:, None]
    local = (a + t * (b - a) - obstacle.position) @ obstacle.rotation
    return min(shape_sdf(obstacle.code, p, obstacle.params()) for p in local) - radius


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from(sorted(SHAPES)), a=point, b=point, radius=st.floats(0.0, 0.08))
def test_capsule_distances_are_the_dense_minimum_inside_and_out(kind, a, b, radius):
    obstacle = SHAPES[kind]
    a, b = np.array(a), np.array(b)
    assert obstacle.distance(a, b, radius) == pytest.approx(_dense(obstacle, a, b, radius), abs=3e-4)


def test_closed_forms():
    ball = Obstacle.sphere(0.1, [0.0, 0.0, 0.0])
    assert ball.distance([0.3, -1.0, 0.0], [0.3, 1.0, 0.0], 0.05) == pytest.approx(0.15)
    floor = Obstacle.plane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    assert floor.distance([0.0, 0.0, 0.4], [1.0, 0.0, -0.1], 0.02) == pytest.approx(-0.12)  # through the floor
    crate = Obstacle.box((0.2, 0.2, 0.2), [0.0, 0.0, 0.0])
    assert crate.distance([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.0) == pytest.approx(-0.1)  # the centre: deepest
    assert crate.distance([0.5, 0.0, 0.0], [0.5, 1.0, 0.0], 0.0) == pytest.approx(0.4)


def test_bad_obstacles_are_refused():
    with pytest.raises(ArmadaptError, match="positive sizes"):
        Obstacle.box((0.1, -0.2, 0.1), [0, 0, 0])
    with pytest.raises(ArmadaptError, match="non-zero normal"):
        Obstacle.plane([0, 0, 0], [0, 0, 0])
    with pytest.raises(ArmadaptError, match="kind"):
        Obstacle.from_dict({"kind": "torus"})
    with pytest.raises(ArmadaptError, match="unknown keys"):
        Obstacle.from_dict({"kind": "sphere", "radius": 0.1, "position": [0, 0, 0], "size": [1, 1, 1]})
    with pytest.raises(ArmadaptError, match="needs 'radius'"):
        Obstacle.from_dict({"kind": "sphere", "position": [0, 0, 0]})
    with pytest.raises(ArmadaptError, match="Obstacle"):
        aa.Adapter(aa.Robot.load("panda"), Scene.load("pick_place").load_motions(), aa.HumanPredictor(), "spatial",
                   obstacles=[{"kind": "sphere"}])


@pytest.fixture(scope="module")
def motion():
    return Scene.load("pick_place").load_motions()[0]


def _crate_on_the_path(panda, motion):
    """A 12 cm box centred on the tool's path half-way through the motion."""
    tool = panda.tool_position(motion.mean([0.5])[0])
    return Obstacle.box((0.12, 0.12, 0.12), tool, name="crate")


def _capsule_min(panda, qs, obstacle):
    caps = panda.capsule_clearance
    return min(obstacle.distance(a, b, r) for q in qs for a, b, r in zip(*caps.world_segments(q), caps.prim_r))


FAR_AWAY = Prediction.static([3.0, 3.0, 3.0], 0.08, 0.0, 1.5)


def test_a_deformation_goes_around_a_box_it_would_go_through(panda, panda_mesh, motion):
    crate = _crate_on_the_path(panda, motion)
    rate = 1.0 / motion.duration
    z = np.linspace(0.0, 1.0, 400)
    plain = SpatialDeformer(panda, motion, clock="modelled").solve(0.0, motion.mu_w, FAR_AWAY, rate)
    assert _capsule_min(panda, motion.trajectory(plain.weights, z), crate) < -0.05  # through it
    d = SpatialDeformer(panda, motion, obstacles=[crate], clock="modelled").solve(0.0, motion.mu_w, FAR_AWAY, rate)
    assert d.status == "deformed"
    qs = motion.trajectory(d.weights, z)
    assert _capsule_min(panda, qs, crate) >= 0.02 - 1e-3  # every link keeps the obstacle margin
    mesh = panda_mesh.with_collision("mesh") if panda_mesh.collision != "mesh" else panda_mesh
    a, b = crate.position - [0.06, 0, 0], crate.position + [0.06, 0, 0]
    assert min(mesh.capsule_distance(q, a, b, 0.06) for q in qs[::8]) > 0.0  # and the meshes do not touch it
    assert np.abs(qs[-1] - motion.mean([1.0])[0]).max() < 0.05  # it still arrives


@pytest.mark.parametrize("shape", ["box", "capsule"])
def test_the_obstacle_rows_are_the_distance_derivatives(panda, motion, shape):
    """The rows' gradients ``dd/dq = -n^T J_p`` match finite differences of the body's
    distance to the obstacle at each kept sample outside it (inside a box the distance
    has kinks: the rows carry a subgradient there); a capsule (a person's seated torso)
    in closed form."""
    crate = _crate_on_the_path(panda, motion)
    if shape == "capsule":
        crate = Obstacle.capsule_between(crate.position - [0.0, 0.1, 0.05], crate.position + [0.0, 0.1, 0.05], 0.06,
                                         margin=0.1)
    d = SpatialDeformer(panda, motion, obstacles=[crate], clock="modelled")
    piece = d.problem(0.0, motion.mu_w, FAR_AWAY, 1.0 / motion.duration).obstacles
    state = piece.evaluate(motion.mu_w, jacobian=True)
    caps = panda.capsule_clearance
    rng = np.random.default_rng(0)
    q_fine = piece.path.phi_fine @ motion.weight_matrix(motion.mu_w).T

    def body_distance(q, b):
        a, bb = caps.world_segments(q)
        span = range(caps.body_start[b], caps.body_start[b + 1])
        return min(crate.distance(a[p], bb[p], caps.prim_r[p]) for p in span)

    checked = 0
    for j, b, o in zip(*np.nonzero(np.isfinite(state.slack) & (state.slack < 0.2)), strict=True):
        q = q_fine[state.sample[j, b, o]]
        if body_distance(q, b) <= 0.0:
            continue
        dq = rng.standard_normal(panda.nq)
        h = 1e-6
        numeric = (body_distance(q + h * dq, b) - body_distance(q - h * dq, b)) / (2 * h)
        assert numeric == pytest.approx(state.jacobian[j, b, o] @ dq, abs=2e-4)
        checked += 1
    assert checked >= 10


def test_the_taught_ends_are_exempt_a_base_on_its_table_is_not_a_violation(panda, motion):
    table = Obstacle.plane([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], name="table")
    d = SpatialDeformer(panda, motion, obstacles=[table], clock="modelled")
    assert d.exempt[:, 0].any() and not d.exempt[:, 0].all()  # the base's bodies, not the arm's
    out = d.solve(0.0, motion.mu_w, FAR_AWAY, 1.0 / motion.duration)
    assert out.status == "clear"


def test_slowing_stops_before_an_obstacle_on_the_path(panda, motion):
    crate = _crate_on_the_path(panda, motion)
    scaler = TemporalScaler(panda, motion, obstacles=[crate])
    scaler.reset(0.0, 1.0 / motion.duration, 0.0)
    plan = scaler.update(0.0, motion.mu_w, FAR_AWAY)
    assert plan.status in ("slowing", "stopped", "hard_stop") and plan.z_stop < 0.5
    with aa.Adapter(panda, [motion], aa.HumanPredictor(), "temporal", obstacles=[crate], repeat=False) as adapter:
        qs = [adapter.step((k + 1) * 0.01, np.array([3.0, 3.0, 3.0])).q for k in range(400)]
    assert _capsule_min(panda, qs, crate) >= 0.0
    assert adapter.completed == 0


def test_a_scene_declares_obstacles_in_its_world_frame(tmp_path):
    base = (Scene.load("pick_place").path).read_text()
    text = base.replace("yaw = 0.0", "yaw = 1.5707963267948966") + '''
[[obstacles]]
kind = "box"
name = "shelf"
size = [0.4, 0.2, 0.3]
position = [0.5, 0.0, 0.15]

[[obstacles]]
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
'''
    path = tmp_path / "with_obstacles.toml"
    path.write_text(text)
    (tmp_path / "pick_place").symlink_to(Scene.load("pick_place").path.parent / "pick_place")
    scene = Scene.load(path)
    assert [o.kind for o in scene.obstacles] == ["box", "plane"] and scene.obstacles[0].name == "shelf"
    shelf = scene.robot_frame_obstacles()[0]
    assert np.allclose(shelf.position, [0.0, -0.5, 0.15])  # the base turned a quarter: world x is robot -y
    path.write_text(text.replace('size = [0.4, 0.2, 0.3]', 'size = [0.4, 0.2]'))
    with pytest.raises(ArmadaptError, match="obstacles\\[0\\].size"):
        Scene.load(path)
