import numpy as np
import pinocchio as pin
import pytest

from armadapt.kinematics import JointChain


@pytest.mark.parametrize("name", ["panda", "ur5", "xarm7"])
def test_forward_kinematics_and_point_jacobians_match_pinocchio(robots, name):
    robot = robots[name]
    model, data = robot.model, robot.model.createData()
    chain = JointChain.from_model(model)
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.lower, robot.upper, (20, robot.nq))
    rots, origins = chain.forward(q)
    for k in range(len(q)):
        pin.computeJointJacobians(model, data, q[k])
        for j in range(1, model.njoints):
            assert np.allclose(rots[k, j], data.oMi[j].rotation, atol=1e-12)
            assert np.allclose(origins[k, j], data.oMi[j].translation, atol=1e-12)
            point = rng.uniform(-1, 1, 3)
            j6 = pin.getJointJacobian(model, data, j, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            expected = j6[:3] - pin.skew(point - data.oMi[j].translation) @ j6[3:]
            assert np.allclose(chain.point_jacobian(rots, origins, k, j, point), expected, atol=1e-12)
