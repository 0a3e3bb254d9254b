r"""The cart-pole plant against Gymnasium's ``CartPole-v1``: the same trajectories first, then steps per second.

``CartPole(M=1, m=0.1, l=0.5, g=9.8, force_limit=10, pole="rod")`` is Gymnasium's model (a
uniform rod of half-length ``l``; action 0/1 is a force of -10/+10 N; ``tau = 0.02`` s).
Gymnasium orders the state ``(x, x_dot, theta, theta_dot)``, ours is ``(x, theta, x_dot,
theta_dot)``. Its default ``kinematics_integrator="euler"`` is explicit Euler, ``s + tau f(s)``,
which is torchfield's ``Euler``: :func:`check_trajectories` steps both from the same starts
under the same actions and compares. Ours is timed with RK4 (four evaluations of ``f`` a step)
and, for equal work, with Euler, at one torch thread (numpy's elementwise ops use one core).
RK4 is also timed as ``torch.compile(plant.step)``, which fuses each step into one kernel.
Target: at batch 4096 an RK4 step costs at most 1.0x Gymnasium's vectorized Euler step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium
import numpy as np
import torch
from gymnasium.envs.classic_control.cartpole import CartPoleEnv, CartPoleVectorEnv

from plants import CartPole
from torchfield import no_validation

from .timing import medians, threads, top_ops

NAME = "cart-pole vs Gymnasium"
DT, FORCE = 0.02, 10.0
SWAP = [0, 2, 1, 3]  # Gymnasium (x, x_dot, theta, theta_dot) <-> ours (x, theta, x_dot, theta_dot)
TARGET, TARGET_BATCH = 1.0, 4096
TOL64, TOL32 = 1e-12, 1e-4


def make_plant(dtype: torch.dtype = torch.float32) -> CartPole:
    """Gymnasium's model, its constants built in ``dtype`` (built in float32 and then cast, ``m = 0.1``
    would keep its float32 rounding)."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        return CartPole(M=1.0, m=0.1, l=0.5, g=9.8, force_limit=FORCE, pole="rod")
    finally:
        torch.set_default_dtype(previous)


def forces(actions: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Gymnasium's actions in {0, 1} as forces in {-10, +10} N, same shape."""
    return torch.from_numpy(np.where(np.asarray(actions) == 1, FORCE, -FORCE)).to(dtype)


def start_states(n: int, seed: int = 0, spread: float = 0.2) -> np.ndarray:
    """``(n, 4)`` float64 states in Gymnasium's order, drawn by its vector env's reset."""
    env = CartPoleVectorEnv(num_envs=n)
    env.reset(seed=seed, options={"low": -spread, "high": spread})
    return np.array(env.state.T, dtype=np.float64)


def gym_trajectories(starts: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gymnasium's single env and its vector env from ``starts`` ``(n, 4)`` under ``actions``
    ``(steps, n)``, termination ignored: two float64 state arrays ``(steps + 1, n, 4)``."""
    steps, n = actions.shape
    single = np.empty((steps + 1, n, 4))
    env = CartPoleEnv()
    env.reset(seed=0)
    for i in range(n):
        env.state = single[0, i] = starts[i].copy()
        for k in range(steps):
            env.steps_beyond_terminated = None  # silences its "step after termination" warning
            env.step(int(actions[k, i]))
            single[k + 1, i] = env.state
    vector = np.empty_like(single)
    venv = CartPoleVectorEnv(num_envs=n, max_episode_steps=steps + 1)
    venv.reset(seed=0)
    venv.state, vector[0] = starts.T.copy(), starts
    for k in range(steps):
        venv.prev_done[:] = False  # no env is reset on this step, whatever the last one returned
        venv.step(actions[k].astype(np.int64))
        vector[k + 1] = venv.state.T
    return single, vector


def our_trajectory(starts: np.ndarray, actions: np.ndarray, method: str, dtype: torch.dtype) -> np.ndarray:
    """Our plant from the same starts and actions: ``(steps + 1, n, 4)`` float64, in Gymnasium's order."""
    plant = make_plant(dtype)
    y = torch.from_numpy(starts[:, SWAP].copy()).to(dtype)
    out = [y]
    with torch.no_grad():
        for force in forces(actions, dtype):
            out.append(y := plant.step(y, force, dt=DT, method=method))
    return torch.stack(out).double().numpy()[:, :, SWAP]


def check_trajectories(steps: int = 50, n: int = 16, seed: int = 0) -> dict:
    """Max abs differences between both sides' trajectories from the same starts and random actions."""
    starts = start_states(n, seed)
    actions = np.random.default_rng(seed).integers(0, 2, size=(steps, n))
    single, vector = gym_trajectories(starts, actions)
    check = {"steps": steps, "trajectories": n, "max_abs_state": float(np.abs(single).max()),
             "gym_single_vs_vector": float(np.abs(single - vector).max())}
    for method, dtype in (("euler", torch.float64), ("euler", torch.float32), ("rk4", torch.float64)):
        diff = float(np.abs(our_trajectory(starts, actions, method, dtype) - single).max())
        check[f"ours_{method}_{str(dtype)[6:]}_vs_gym"] = diff
    check["passed"] = (check["gym_single_vs_vector"] <= TOL64 and check["ours_euler_float64_vs_gym"] <= TOL64
                       and check["ours_euler_float32_vs_gym"] <= TOL32)
    return check


def our_chunk(batch: int, method: str, actions: Sequence[np.ndarray],
              compiled: bool = False) -> Callable[[], torch.Tensor]:
    """``len(actions)`` float32 plant steps of a ``(batch, 4)`` state from a fixed start
    (``compiled``: each step through ``torch.compile``, compiled here on a first chunk)."""
    plant = make_plant()
    start = torch.from_numpy(start_states(batch)[:, SWAP].copy()).float()
    fs = [forces(a) for a in actions]

    def step(y: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        return plant.step(y, force, dt=DT, method=method)

    step = torch.compile(step) if compiled else step

    def chunk() -> torch.Tensor:
        y = start
        for force in fs:
            y = step(y, force)
        return y

    if compiled:
        chunk()

    return chunk


def gym_chunk(batch: int, actions: Sequence[np.ndarray]) -> Callable[[], None]:
    """``len(actions)`` steps of Gymnasium: the single ``CartPoleEnv`` (reset when an episode ends, as a
    user's loop would) at batch 1, else ``make_vec("CartPole-v1")`` (its auto-reset on, as shipped)."""
    if batch == 1:
        env, scalar = CartPoleEnv(), [int(a[0]) for a in actions]
        env.reset(seed=0)

        def single() -> None:
            for a in scalar:
                if any(env.step(a)[2:4]):
                    env.reset()

        return single
    venv = gymnasium.make_vec("CartPole-v1", num_envs=batch, vectorization_mode="vector_entry_point")
    venv.reset(seed=0)
    return lambda: [venv.step(a) for a in actions]


def run(quick: bool = False, batches: Sequence[int] = (1, TARGET_BATCH), chunk: int = 50,
        check_steps: int = 50) -> dict:
    """Check the trajectories, then time RK4, Euler and Gymnasium in turn at each batch size."""
    repeats, target = (3, 0.02) if quick else (9, 0.1)
    rng = np.random.default_rng(1)
    rows, notes = [], []
    with threads(1), torch.no_grad(), no_validation():
        check = check_trajectories(steps=check_steps)
        for batch in batches:
            actions = [rng.integers(0, 2, size=batch) for _ in range(chunk)]
            rk4, euler = our_chunk(batch, "rk4", actions), our_chunk(batch, "euler", actions)
            fused = our_chunk(batch, "rk4", actions, compiled=True)
            t_rk4, t_euler, t_fused, t_gym = medians([rk4, euler, fused, gym_chunk(batch, actions)], repeats=repeats,
                                                     target=target)
            peer = "CartPoleEnv" if batch == 1 else "CartPoleVectorEnv"
            for method, t in (("rk4", t_rk4), ("euler", t_euler), ("rk4 compiled", t_fused)):
                graded = method.startswith("rk4") and batch >= TARGET_BATCH
                rows.append({"case": f"batch={batch} ours {method} vs {peer} euler", "batch": batch,
                             "ours_us_per_step": 1e6 * t / chunk, "peer_us_per_step": 1e6 * t_gym / chunk,
                             "ours_steps_per_s": batch * chunk / t, "peer_steps_per_s": batch * chunk / t_gym,
                             "cost_ratio": t / t_gym, "target": f"<= {TARGET:g}x" if graded else None,
                             "met": t / t_gym <= TARGET if graded else None})
            if rows[-3]["met"] is False:
                profile = top_ops(our_chunk(batch, "rk4", actions[:1]))
                notes.append(f"batch {batch}: our RK4 step costs {rows[-3]['cost_ratio']:.2f}x, over the "
                             f"{TARGET:g}x target; profile of one step: {profile}")
            if rows[-1]["met"] is False:
                profile = top_ops(our_chunk(batch, "rk4", actions[:1], compiled=True),
                                  kinds=("aten::", "## Call CompiledFxGraph", "TorchDynamo"))
                notes.append(f"batch {batch}: the compiled RK4 step costs {rows[-1]['cost_ratio']:.2f}x; "
                             f"profile of one step: {profile}")
    notes += [
        "Gymnasium steps float64 numpy state and returns float32 observations; ours is float32. Its vector step "
        "includes its auto-reset bookkeeping (a random draw, masked writes) and the observation copy",
        "the compiled step is one fused C++ loop, but inductor emits scalar std::sin / std::cos there: the "
        "angle is a strided column of the (B, 4) state, a load it does not vectorize (8 scalar sines and "
        "cosines per sample per RK4 step, against Gymnasium's one each, vectorized by numpy)",
        "batch 1 measures per-call overhead on both sides: each torch op of our step pays its fixed dispatch cost "
        "on a (1, 4) state, while Gymnasium's single env works on Python and numpy scalars",
    ]
    return {"name": NAME, "check": check, "rows": rows, "notes": notes}
