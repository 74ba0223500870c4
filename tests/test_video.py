"""The animation of cases 1 and 3 (``reproduce_paper --video``) and the drawn vehicle state."""

import math

import numpy as np
import pytest

from controllers import CONTROLLERS
from experiments.paper import TABLE3, make_case_env
from hermies_env.render import VehicleState, wheel_to_world

pytest.importorskip("matplotlib")
iio = pytest.importorskip("imageio.v3")

SHORT = {"angle_deg": 10.0}


def test_wheel_to_world_turns_each_vector_by_its_wheel_heading():
    v = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 4.0]])
    heading = np.array([math.pi / 2, math.pi / 2, math.pi])
    np.testing.assert_allclose(
        wheel_to_world(v, heading), [[0.0, 1.0], [-2.0, 0.0], [-3.0, -4.0]], atol=1e-12
    )


def test_drawn_tyre_forces_are_the_plant_forces_at_their_friction_use():
    case = TABLE3[2]  # case 3: force control, the wheels pull against each other
    env = make_case_env(case, **SHORT)
    policy = CONTROLLERS[case.controller].from_env(env)
    obs, _ = env.reset(seed=0)
    policy.reset()
    for _ in range(500):  # into the motion
        obs = env.step(policy.predict(obs)[0])[0]
    plant = env.unwrapped.plant
    state = VehicleState.of(plant)
    assert state.utilization.min() > 0.2
    # a rotation keeps |F|; friction use is |F| / (mu N)
    np.testing.assert_allclose(np.hypot(*state.tyre_force.T), np.hypot(*plant.contact.force.T), rtol=1e-12)
    np.testing.assert_allclose(state.utilization, np.hypot(*state.tyre_force.T) / plant.friction_limit)
    np.testing.assert_allclose(state.pose, plant.pose)
    env.close()


def test_video_writes_a_multi_frame_gif(tmp_path):
    from experiments.reproduce_paper import write_video

    every, hold_s, fps = 150, 1.5, 10.0
    n_steps = make_case_env(TABLE3[0], **SHORT).unwrapped.plan.n_steps
    kept = list(range(1, n_steps + 1, every))
    expected = len(kept) + (kept[-1] != n_steps)  # every 150th step from the first, and the last
    path = write_video(tmp_path / "v.gif", frame_every=every, fps=fps, hold_s=hold_s, **SHORT)
    assert path == tmp_path / "v.gif"
    assert [p.name for p in tmp_path.iterdir()] == ["v.gif"]  # no temporary file left
    frames = iio.imread(path, index=None)
    assert frames.ndim == 4 and frames.shape[0] == expected and frames.shape[3] == 3
    assert frames.shape[1] > 300 and frames.shape[2] > 700
    # every frame differs from the one before (time, vehicle, path)
    assert all(np.any(frames[i] != frames[i + 1]) for i in range(expected - 1))
    assert iio.immeta(path, index=0)["duration"] == pytest.approx(1000.0 / fps)
    assert iio.immeta(path, index=expected - 1)["duration"] == pytest.approx(1000.0 * hold_s)


def test_video_refuses_what_it_cannot_draw(tmp_path):
    from experiments.reproduce_paper import write_video

    with pytest.raises(ValueError, match="frame_every"):
        write_video(tmp_path / "v.gif", frame_every=0, **SHORT)
    with pytest.raises(ValueError, match="experiment-1"):
        write_video(tmp_path / "v.gif", cases=(1, 5), **SHORT)
    assert not any(tmp_path.iterdir())
