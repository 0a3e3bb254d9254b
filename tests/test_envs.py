"""The Gymnasium environments: checker, physics against the plants, vector semantics, bad input."""

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import plants.envs as envs  # noqa: E402
from plants import CartPole, SimplestWalker, SwingLegPD  # noqa: E402
from plants.envs import CartPoleEnv, CartPoleVectorEnv, ControllerPolicy, WalkerEnv, WalkerStrideEnv, WalkerVectorEnv  # noqa: E402

ENVS = {
    "cartpole": lambda: CartPoleEnv(),
    "cartpole-balance": lambda: CartPoleEnv(termination="balance"),
    "walker-torque": lambda: WalkerEnv(),
    "walker-gain": lambda: WalkerStrideEnv(),
}


@pytest.mark.parametrize("name", sorted(ENVS))
def test_every_env_passes_gymnasiums_checker(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice on unbounded and unnormalised boxes
        check_env(ENVS[name]())


@pytest.mark.parametrize("env_id", sorted(envs.IDS))
def test_registered_ids_make_time_limited_envs(env_id):
    env = gym.make(env_id)
    assert env.spec.max_episode_steps == envs.IDS[env_id][1]
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    again, _ = gym.make(env_id).reset(seed=3)
    np.testing.assert_array_equal(obs, again)


def test_the_module_prefix_imports_the_package_first():
    code = ("import gymnasium as gym; e = gym.make('plants.envs:torchfield/CartPole-v0', termination='track');"
            "print(e.unwrapped.task.termination)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "track"


def test_import_plants_does_not_import_gymnasium():
    code = "import sys, plants, torchfield; print('gymnasium' in sys.modules, 'train' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_cartpole_env_steps_the_thesis_plant_at_its_control_period():
    env = CartPoleEnv()
    env.reset(options={"theta": math.pi / 6})
    plant = CartPole().double()
    state = plant.initial_state(1, theta=math.pi / 6)
    for force in (3.0, -10.0, 0.5, 7.0):
        obs, reward, terminated, truncated, _ = env.step(np.array([force], dtype=np.float32))
        state = plant.step(state, torch.tensor([force], dtype=torch.float64), dt=0.025)
        np.testing.assert_allclose(env.state, state[0].numpy(), rtol=0, atol=1e-12)
        assert reward == 0.0 and not terminated and not truncated  # 30 degrees is outside the 12-degree band
    env.reset(options={"state": [0.0, 0.05, 0.0, 0.0]})
    assert env.step(np.zeros(1, dtype=np.float32))[1] == 1.0


def test_cartpole_terminations_follow_the_track_and_the_balance_band():
    for termination, start, ends in ((None, [2.5, 0.0, 0.0, 0.0], False), ("track", [2.5, 0.0, 0.0, 0.0], True),
                                     ("track", [0.0, 0.5, 0.0, 0.0], False), ("balance", [0.0, 0.5, 0.0, 0.0], True)):
        env = CartPoleEnv(termination=termination)
        env.reset(options={"state": start})
        assert env.step(np.zeros(1, dtype=np.float32))[2] is ends, (termination, start)


def test_cartpole_episode_truncates_at_400_steps():
    env = gym.make("torchfield/CartPole-v0")
    env.reset(seed=0, options={"theta": math.pi})
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        assert not terminated
        steps += 1
    assert steps == 400


def _pd_torque(state: np.ndarray, k: float = 100.0, phi_ref: float = -0.3) -> float:
    return k * (phi_ref - state[1]) - math.sqrt(k) * state[3]


def test_walker_torque_mode_walks_under_wisses_feedback_and_falls_without_it():
    env = WalkerEnv()
    obs, _ = env.reset(options={"v": (0.02, -0.39)})
    strikes, total, effort = 0, 0.0, 0.0
    for _ in range(500):  # 5 s
        torque = np.float32(np.clip(_pd_torque(env.state), -100, 100))
        obs, reward, terminated, _, info = env.step(np.array([torque]))
        strikes += info["heel_strike"]
        total += reward
        effort += float(torque) ** 2 * 0.01
        assert not terminated
    continuous = SimplestWalker(0.009, SwingLegPD(100.0)).double().rollout(
        torch.tensor([[0.02, -0.39]], dtype=torch.float64), 5.0)
    assert abs(strikes - int(continuous.strikes[0])) <= 1  # the held torque walks the continuous law's gait
    assert effort == pytest.approx(float(continuous.effort[0]), rel=0.35)  # held over 0.01 s, it costs more
    assert total == pytest.approx(5.0 - 1e-3 * effort, abs=1e-6)  # time walked less w times the effort
    env.reset(options={"v": (0.02, -0.39)})
    steps = next((i for i in range(2000) if env.step(np.zeros(1, dtype=np.float32))[2]), None)
    assert steps is not None and steps < 1000  # the passive walker falls from the thesis's start


def test_walker_gain_mode_takes_one_stride_per_step_as_the_stride_map():
    env = WalkerStrideEnv()
    obs, _ = env.reset(options={"v": (0.2003, -0.1998)})
    walker = SimplestWalker(0.009, SwingLegPD(20.0)).double()
    v = torch.tensor([[0.2003, -0.1998]], dtype=torch.float64)
    for _ in range(3):
        obs, reward, terminated, _, info = env.step(np.array([20.0], dtype=np.float32))
        v, step_time, _ = walker.stride(v, dt=env.dt)
        np.testing.assert_allclose(env.state, v[0].numpy(), rtol=0, atol=1e-12)
        assert reward == 1.0 and not terminated and info["step_time"] == pytest.approx(float(step_time[0]))
    env.reset(options={"v": (0.02, -0.39)})
    _, reward, terminated, _, info = env.step(np.array([5.0], dtype=np.float32))
    assert terminated and reward == 0.0 and "step_time" not in info  # a low gain falls from there


@pytest.mark.parametrize("name", sorted(ENVS))
def test_bad_actions_name_the_shape_and_bounds(name):
    env = ENVS[name]()
    env.reset(seed=0)
    low, high = env.action_space.low[0], env.action_space.high[0]
    with pytest.raises(ValueError, match=r"`action` must have shape \(1,\)"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match=r"`action` must have shape \(1,\)"):
        env.step(0.0)
    with pytest.raises(ValueError, match=rf"`action` must lie in \[{low:g}, {high:g}\]"):
        env.step(np.array([high + 1.0], dtype=np.float32))
    with pytest.raises(ValueError, match="`action` must be finite"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="`action` must be an array"):
        env.step("left")
    with pytest.raises(ValueError, match="`action` must be real numbers"):
        env.step(np.array([1.0 + 2.0j]))  # not taken as its real part
    with pytest.raises(ValueError, match="`action` must be real numbers"):
        env.step(torch.tensor([1.0 + 2.0j]))


@pytest.mark.parametrize("name", sorted(ENVS))
def test_a_policys_tensor_with_a_graph_is_an_action(name):
    env = ENVS[name]()
    env.reset(seed=0)
    high = float(env.action_space.high[0])
    weight = torch.tensor(0.5 * high, dtype=torch.float64, requires_grad=True)
    by_tensor = env.step((weight * torch.ones(1)).to(torch.float32))  # carries a graph
    env.reset(seed=0)
    by_array = env.step(np.array([0.5 * high], dtype=np.float32))
    assert by_tensor[1] == by_array[1] and np.array_equal(by_tensor[0], by_array[0])


def test_bad_options_name_the_argument():
    with pytest.raises(ValueError, match="`termination`"):
        CartPoleEnv(termination="wall")
    with pytest.raises(ValueError, match="`force_limit`"):
        CartPoleEnv(force_limit=-1.0)
    with pytest.raises(TypeError, match="`init_range`"):
        CartPoleEnv(init_range="wide")
    with pytest.raises(TypeError, match="action"):  # one env per action type
        WalkerEnv(action="gain")
    with pytest.raises(ValueError, match="`gamma`"):
        WalkerEnv(gamma=0.5)
    with pytest.raises(ValueError, match="`render_mode`"):
        CartPoleEnv(render_mode="human")
    with pytest.raises(ValueError, match="unknown key"):
        CartPoleEnv().reset(options={"angle": 1.0})
    with pytest.raises(ValueError, match="`state` must be 4 finite numbers"):
        CartPoleEnv().reset(options={"state": [0.0, np.inf, 0.0, 0.0]})
    with pytest.raises(RuntimeError, match="reset"):
        WalkerEnv().step(np.zeros(1, dtype=np.float32))
    with pytest.raises(ValueError, match="`num_envs`"):
        CartPoleVectorEnv(0)


def test_one_batched_step_equals_n_single_env_steps():
    n = 16
    vec = CartPoleVectorEnv(n)
    obs, _ = vec.reset(seed=5)
    singles = [CartPoleEnv() for _ in range(n)]
    for env, row in zip(singles, vec.state.numpy()):
        env.reset(options={"state": row})
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = rng.uniform(-10, 10, size=(n, 1)).astype(np.float32)
        obs, rewards, terminated, _, _ = vec.step(actions)
        for i, env in enumerate(singles):
            o, r, t, _, _ = env.step(actions[i])
            np.testing.assert_allclose(vec.state[i].numpy(), env.state, rtol=0, atol=1e-12)
            assert r == rewards[i] and t == terminated[i]
            np.testing.assert_array_equal(obs[i], o)


def test_4096_cartpoles_step_as_one_tensor_and_hold_their_spaces():
    vec = CartPoleVectorEnv(4096, termination="balance")
    obs, _ = vec.reset(seed=0)
    assert vec.observation_space.shape == (4096, 4) and vec.action_space.shape == (4096, 1)
    assert vec.single_observation_space.shape == (4,) and vec.single_action_space.shape == (1,)
    assert vec.observation_space.contains(obs)
    ended = np.zeros(4096, dtype=bool)
    for _ in range(60):
        obs, rewards, terminated, truncated, _ = vec.step(vec.action_space.sample())
        assert obs.shape == (4096, 4) and obs.dtype == np.float32 and rewards.shape == (4096,)
        ended |= terminated
    assert 0 < ended.sum() < 4096  # random forces topple some poles within 1.5 s, not all


def test_vector_env_autoresets_on_the_next_step_and_truncates():
    vec = CartPoleVectorEnv(3, termination="track", max_episode_steps=5)
    start = np.array([[2.39, 0.0, 5.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.1, 0.0, 0.0]])
    vec.reset(seed=1, options={"state": start})
    zero = np.zeros((3, 1), dtype=np.float32)
    obs, rewards, terminated, truncated, _ = vec.step(zero)
    assert terminated.tolist() == [True, False, False] and not truncated.any()
    obs, rewards, terminated, truncated, _ = vec.step(zero)  # env 0 restarts, its action ignored
    assert rewards[0] == 0.0 and not terminated[0] and np.abs(obs[0]).max() <= 0.05
    for _ in range(3):
        obs, rewards, terminated, truncated, _ = vec.step(zero)
    assert truncated.tolist() == [False, True, True]  # env 0 is 3 steps into its second episode
    obs, rewards, _, truncated, _ = vec.step(zero)  # envs 1 and 2 restart
    assert not truncated.any() and rewards[1:].tolist() == [0.0, 0.0] and np.abs(obs[1:]).max() <= 0.05
    obs, _, _, truncated, _ = vec.step(zero)
    assert truncated.tolist() == [True, False, False]


def test_vector_env_resets_only_the_masked_envs():
    vec = CartPoleVectorEnv(4)
    vec.reset(seed=0)
    before = vec.state
    vec.reset(options={"reset_mask": np.array([True, False, True, False])})
    after = vec.state
    assert torch.equal(after[[1, 3]], before[[1, 3]]) and not torch.equal(after[[0, 2]], before[[0, 2]])
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": [True] * 4})
    with pytest.raises(ValueError, match=r"`action` must have shape \(4, 1\)"):
        vec.step(np.zeros(4, dtype=np.float32))


def test_vector_entry_point_builds_the_batched_env():
    vec = gym.make_vec("torchfield/CartPole-v0", num_envs=8, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, CartPoleVectorEnv) and vec.num_envs == 8


class _Gain(torch.nn.Module):
    def __init__(self, gains):
        super().__init__()
        self.gains = torch.nn.Parameter(torch.tensor(gains, dtype=torch.float64))

    def forward(self, obs):
        return obs @ self.gains


def test_policy_adapter_drives_a_standard_env_and_clips_to_its_box():
    env = gym.make("Pendulum-v1")
    policy = ControllerPolicy(_Gain([0.0, 0.0, 100.0]), env.observation_space, env.action_space)
    obs, _ = env.reset(seed=0)
    action = policy(obs)
    assert action.shape == (1,) and action.dtype == np.float32
    assert action[0] == np.float32(np.clip(100.0 * float(obs[2]), -2.0, 2.0))
    assert env.action_space.contains(action)
    env.step(action)
    with pytest.raises(TypeError, match="`action_space` must be a gymnasium Box"):
        ControllerPolicy(_Gain([0.0]), env.observation_space, gym.spaces.Discrete(2))


def test_policy_adapter_runs_a_field_controller_with_its_state():
    import torchfield as tf

    coder = tf.VectorCoder(21, -0.5, 0.5, weights=[0.0, 1.0, 0.0, 0.0], mode="soft", width=0.1)
    field = tf.NeuralField(21, tf.Gaussian(1.0, 2.0, radius=5), tau=0.1, rest=-0.1)
    ctl = tf.LayeredController(coder, field, tf.ValueMapDecoder(torch.linspace(-10, 10, 21)),
                               input_connection=tf.Connection(21, tf.Gaussian(1.0, 1.0, radius=3)))
    env = CartPoleEnv()
    policy = ControllerPolicy(ctl, env.observation_space, env.action_space)
    obs, _ = env.reset(options={"theta": 0.2})
    policy.reset()
    first = policy(obs)
    state = policy._state.clone()
    assert policy(obs)[0] != first[0] or not torch.equal(policy._state, state)  # the field moved on
    policy.reset()
    np.testing.assert_array_equal(policy(obs), first)  # and starts again from rest
    policy.reset(4)
    with pytest.raises(ValueError, match="reset for 4"):
        policy(obs[None])


def test_batched_walkers_step_as_single_torque_mode_walkers_through_heel_strikes():
    from plants.envs import WalkerVectorEnv

    n = 6
    vec = WalkerVectorEnv(n)
    vec.reset(seed=2)
    singles = [WalkerEnv() for _ in range(n)]
    for env, row in zip(singles, vec.state[:, :4].numpy()):
        env.reset(options={"state": row})
    strikes = 0
    for _ in range(150):  # 1.5 s: every walker strikes at least once
        torques = np.array([[np.clip(_pd_torque(env.state), -100, 100)] for env in singles], dtype=np.float32)
        obs, rewards, terminated, _, _ = vec.step(torques)
        for i, env in enumerate(singles):
            o, r, t, _, info = env.step(torques[i])
            strikes += info["heel_strike"]
            np.testing.assert_allclose(vec.state[i, :4].numpy(), env.state, rtol=0, atol=1e-12)
            assert r == pytest.approx(rewards[i], abs=1e-15) and t == terminated[i]
    assert strikes >= n


def test_walker_vector_env_restarts_a_fallen_walker_and_refuses_the_gain_mode():
    from plants.envs import WalkerVectorEnv

    vec = WalkerVectorEnv(2, max_episode_steps=10_000)
    fallen = [1.6, 3.2, 0.0, 0.0]  # the stance leg already past pi/2
    vec.reset(seed=0, options={"state": np.array([fallen, [0.2, 0.4, -0.2, 0.05]])})
    zero = np.zeros((2, 1), dtype=np.float32)
    _, _, terminated, _, _ = vec.step(zero)
    assert terminated.tolist() == [True, False]
    obs, rewards, terminated, _, _ = vec.step(zero)
    assert rewards[0] == 0.0 and not terminated.any() and abs(obs[0, 0] - 0.02) <= 0.01 + 1e-6
    with pytest.raises(TypeError, match="action"):  # a gain per stride is WalkerStrideEnv's
        WalkerVectorEnv(2, action="gain")


def test_a_direct_field_controller_balances_the_registered_cartpole_on_its_track():
    import torchfield as tf

    env = gym.make("torchfield/CartPole-v0", termination="track")
    coder = tf.VectorCoder(21, -0.5, 0.5, weights=[0.05, 1.0, 0.1, 0.2])
    policy = ControllerPolicy(tf.LayeredController.direct(coder, tf.ArgmaxDecoder(21, -10.0, 10.0)),
                              env.observation_space, env.action_space)
    obs, _ = env.reset(seed=0, options={"theta": 0.1})
    policy.reset()
    total, steps, terminated, truncated = 0.0, 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total, steps = total + reward, steps + 1
    assert truncated and not terminated and steps == 400 and total == 400.0


VECTOR_ENVS = {
    "cartpole-vector": lambda **kw: CartPoleVectorEnv(3, **kw),
    "walker-vector": lambda **kw: envs.WalkerVectorEnv(3, **kw),
}


@pytest.mark.parametrize("name", sorted(VECTOR_ENVS))
def test_vector_envs_refuse_bad_actions_naming_the_batched_shape_and_bounds(name):
    vec = VECTOR_ENVS[name]()
    vec.reset(seed=0)
    before = vec.state
    high = float(vec.single_action_space.high[0])
    with pytest.raises(ValueError, match=r"`action` must have shape \(3, 1\)"):
        vec.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match=r"`action` must have shape \(3, 1\)"):
        vec.step(np.zeros((2, 1), dtype=np.float32))
    too_big = np.zeros((3, 1), dtype=np.float32)
    too_big[1, 0] = high * 1.5
    with pytest.raises(ValueError, match=rf"`action` must lie in \[{-high:g}, {high:g}\]"):
        vec.step(too_big)
    with pytest.raises(ValueError, match="`action` must be finite"):
        vec.step(np.full((3, 1), np.nan))
    assert torch.equal(vec.state, before)  # a refused action steps nothing


@pytest.mark.parametrize("env_id", sorted(envs.IDS))
def test_registered_envs_refuse_bad_actions_through_gymnasiums_wrappers(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"`action` must have shape \(1,\)"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match=r"`action` must lie in"):
        env.step(env.action_space.high + 1.0)


def _dark(image: np.ndarray, color) -> np.ndarray:
    """``(K, 2)`` row and column of the pixels of exactly ``color``."""
    return np.argwhere((image == np.asarray(color, dtype=np.uint8)).all(axis=2))


@pytest.mark.parametrize("name", sorted(ENVS))
def test_every_env_renders_rgb_arrays_and_declares_the_mode(name):
    from plants.envs import rendering

    assert "rgb_array" in type(ENVS[name]()).metadata["render_modes"]
    fps = {"walker-gain": 1, "walker-torque": 100}.get(name, 40)  # a stride, 0.01 s, 0.025 s per step
    assert ENVS[name]().metadata["render_fps"] == fps
    env = {"cartpole": lambda: CartPoleEnv(render_mode="rgb_array"),
           "cartpole-balance": lambda: CartPoleEnv(termination="balance", render_mode="rgb_array"),
           "walker-torque": lambda: WalkerEnv(render_mode="rgb_array"),
           "walker-gain": lambda: WalkerStrideEnv(render_mode="rgb_array")}[name]()
    with pytest.raises(RuntimeError, match="reset"):
        env.render()
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (rendering.HEIGHT, rendering.WIDTH, 3) and first.dtype == np.uint8
    assert (first != 255).any(axis=2).mean() > 0.002  # something is drawn on the white background
    action = env.action_space.high if name.startswith("cartpole") else np.array([100.0], dtype=np.float32)
    for _ in range(5):
        env.step(action)
    assert not np.array_equal(env.render(), first)  # the picture follows the state


def test_the_cartpole_frame_puts_the_cart_and_pole_where_the_state_says():
    from plants.envs import rendering

    env = CartPoleEnv(render_mode="rgb_array")
    env.reset(options={"state": [1.0, 0.5, 0.0, 0.0]})
    image = env.render()
    scale = rendering.WIDTH / (2 * (2.4 + 0.6))  # pixels per metre of the 6 m view
    cart = _dark(image, rendering.CART)
    assert abs(cart[:, 1].mean() - (1.0 + 3.0) * scale) < 2  # the cart's centre at x = 1 m
    assert np.ptp(cart[:, 1]) == pytest.approx(0.5 * scale, abs=2)  # 0.5 m wide
    pole = _dark(image, rendering.POLE)
    top = pole[pole[:, 0].argmin()]
    tip_x = (1.0 + 3.0 + 0.5 * math.sin(0.5)) * scale
    assert abs(top[1] - tip_x) < 4  # the tip at x + l sin(theta), leaning right for theta > 0
    # the tip l cos(theta) above the axle, its rounded end 0.04 m higher; the cart's top is 0.15 m above the axle
    assert cart[:, 0].min() - top[0] == pytest.approx((0.5 * math.cos(0.5) + 0.04 - 0.15) * scale, abs=1.5)
    env.reset(options={"state": [0.0, -0.5, 0.0, 0.0]})
    left = _dark(env.render(), rendering.POLE)
    assert left[left[:, 0].argmin(), 1] < rendering.WIDTH / 2  # and left for theta < 0


def test_the_walker_frame_puts_the_hip_and_the_swing_foot_where_the_angles_say():
    from plants.envs import rendering

    env = WalkerEnv(gamma=0.0, render_mode="rgb_array")
    theta, phi = 0.3, 0.9
    env.reset(options={"state": [theta, phi, 0.0, 0.0]})
    image = env.render()
    scale = rendering.WIDTH / 3.0  # the 3 m view
    hip = _dark(image, rendering.CART).mean(axis=0)
    foot_row = rendering.HEIGHT - 0.6 * scale  # y = 0 is 0.6 m above the bottom
    assert hip[1] == pytest.approx(rendering.WIDTH / 2 - math.sin(theta) * scale, abs=1.5)
    assert hip[0] == pytest.approx(foot_row - math.cos(theta) * scale, abs=1.5)
    swing = _dark(image, rendering.SWING)
    low = swing[swing[:, 0].argmax()]  # the swing leg's lowest pixel: its foot
    assert low[1] == pytest.approx(rendering.WIDTH / 2 + (-math.sin(theta) + math.sin(theta - phi)) * scale, abs=4)
    assert low[0] == pytest.approx(foot_row - (math.cos(theta) - math.cos(theta - phi)) * scale, abs=4)
    gain = WalkerStrideEnv(render_mode="rgb_array")
    gain.reset(options={"v": (0.2, -0.2)})  # drawn at the heel strike: both feet on the ground
    feet = _dark(gain.render(), rendering.SWING)
    assert abs(feet[:, 0].max() - _dark(gain.render(), rendering.STANCE)[:, 0].max()) <= 3


@pytest.mark.parametrize("size", [{"width": 0}, {"height": -3}, {"width": 600.5}, {"height": True}])
def test_a_frame_of_no_pixels_is_refused_naming_the_size(size):
    """width=0 raised a bare ZeroDivisionError; a negative or fractional size failed inside numpy."""
    from plants.envs import rendering

    name = next(iter(size))
    for draw in (lambda: rendering.draw_cartpole(0.0, 0.1, pole_length=1.0, **size),
                 lambda: rendering.draw_walker(0.1, 0.2, gamma=0.01, **size)):
        with pytest.raises(ValueError, match=f"`{name}` must be a whole number of pixels"):
            draw()
    assert rendering.draw_cartpole(0.0, 0.1, pole_length=1.0, width=60, height=40).shape == (40, 60, 3)

@pytest.mark.parametrize("name", sorted(VECTOR_ENVS))
def test_vector_envs_render_one_frame_per_sub_environment(name):
    vec = VECTOR_ENVS[name](render_mode="rgb_array")
    assert "rgb_array" in type(vec).metadata["render_modes"] and type(vec).metadata["render_fps"] > 0
    vec.reset(seed=4)
    frames = vec.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for row, frame in zip(vec.state.numpy(), frames):
        np.testing.assert_array_equal(frame, vec.task.draw(row))
    assert not np.array_equal(frames[0], frames[1])  # each from its own state


def test_gym_make_and_make_vec_pass_the_render_mode_on():
    env = gym.make("torchfield/CartPole-v0", render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (400, 600, 3)
    vec = gym.make_vec("torchfield/Walker-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       render_mode="rgb_array")
    vec.reset(seed=0)
    assert len(vec.render()) == 2


def test_render_without_a_mode_warns_and_returns_none():
    env = CartPoleEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode='rgb_array'"):
        assert env.render() is None
    vec = CartPoleVectorEnv(2)
    vec.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render mode"):
        assert vec.render() is None


@pytest.mark.parametrize("build", [lambda m: CartPoleEnv(render_mode=m), lambda m: WalkerEnv(render_mode=m),
                                   lambda m: WalkerStrideEnv(render_mode=m),
                                   lambda m: CartPoleVectorEnv(2, render_mode=m),
                                   lambda m: envs.WalkerVectorEnv(2, render_mode=m)])
@pytest.mark.parametrize("mode", ["human", "ansi", "rgb", 3])
def test_an_unknown_render_mode_is_refused_by_name(build, mode):
    with pytest.raises(ValueError, match=r"`render_mode` must be None or 'rgb_array', got"):
        build(mode)


def test_a_diverged_state_renders_the_empty_scene():
    from plants.envs import rendering

    env = CartPoleEnv(render_mode="rgb_array")
    env.reset(options={"state": [0.0, 0.0, 0.0, 0.0]})
    env._state = torch.full((1, 4), float("nan"), dtype=torch.float64)
    image = env.render()
    assert _dark(image, rendering.CART).size == 0 and _dark(image, rendering.GROUND).size > 0


@pytest.mark.parametrize("env_id", sorted(envs.IDS))
def test_the_checker_passes_with_rgb_array_rendering(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice on unbounded and unnormalised boxes
        check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)  # renders every declared mode too


@pytest.mark.parametrize("make", [lambda: CartPoleEnv(), lambda: CartPoleVectorEnv(2), lambda: WalkerEnv(),
                                  lambda: WalkerStrideEnv(), lambda: WalkerVectorEnv(2)])
def test_environments_pickle_mid_episode_and_step_alike(make):
    """Vector-environment workers and RL libraries copy environments by pickling them."""
    import pickle

    env = make()
    env.reset(seed=3)
    action = env.action_space.sample() * 0
    env.step(action)
    copy = pickle.loads(pickle.dumps(env))
    first, second = env.step(action), copy.step(action)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])


@pytest.mark.parametrize("seed", [-1, 1.5, True, "3"])
def test_a_bad_seed_is_refused_naming_it(seed):
    for env in (CartPoleEnv(), CartPoleVectorEnv(2), WalkerEnv()):
        with pytest.raises(ValueError, match="`seed` must be None or a whole number >= 0"):
            env.reset(seed=seed)


def test_a_vector_of_more_environments_than_memory_holds_is_refused():
    for make in (CartPoleVectorEnv, WalkerVectorEnv):
        with pytest.raises(ValueError, match="`num_envs` must be at most 16,777,216"):
            make(10**12)
