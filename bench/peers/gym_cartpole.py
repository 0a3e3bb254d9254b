#!/usr/bin/env python
r"""The cart-pole plant against Gymnasium's ``CartPole-v1``: same physics first, then steps per second.

**Model.** ``CartPole(M=1, m=0.1, l=0.5, g=9.8, force_limit=10, pole="rod")`` is Gymnasium's
model: a uniform rod of half-length ``l`` on a cart, action 0/1 -> force ``F = -10 / +10`` N,
``tau = 0.02`` s. With ``T = M + m`` and ``temp = (F + m l thd^2 sin th) / T``:

.. math::
    \ddot\theta = \frac{g \sin\theta - \cos\theta\,\mathrm{temp}}{l\,(4/3 - m \cos^2\theta / T)},
    \qquad \ddot x = \mathrm{temp} - \frac{m l \ddot\theta \cos\theta}{T}.

Gymnasium orders the state ``(x, x_dot, theta, theta_dot)``; ours is ``(x, theta, x_dot,
theta_dot)`` (the swap ``[0, 2, 1, 3]`` maps one to the other, both ways).

**Integrators.** Gymnasium's default ``kinematics_integrator="euler"`` updates ``x`` from the
*old* ``x_dot`` and ``x_dot`` from the acceleration at the old state (likewise for ``theta``):
that is explicit (forward) Euler, ``s + tau f(s)``, exactly torchfield's ``Euler``. Their other
option (semi-implicit Euler: velocity first, then position from the *new* velocity) is not used
by ``CartPole-v1`` and has no counterpart here. Our benchmarked default is ``RK4`` (4
evaluations of ``f`` per step).

**Check.** Start states from Gymnasium's own ``CartPoleVectorEnv.reset`` (seeded, widened to
``uniform(-0.2, 0.2)``) and one random 0/1 action sequence ``(steps, n)``; we step Gymnasium's
single env (``env.state`` set directly) and vector env (``state`` set directly, ``prev_done``
cleared before each step so no auto-reset fires; termination is ignored) and our plant with
``Euler`` in float64 and float32. Gymnasium integrates in float64 numpy and returns float32
observations; both are compared.

**Timing.** One call = ``chunk`` (50) steps from the same start, actions cycling through
precomputed arrays (``(B,)`` int64 for Gymnasium, ``(B,)`` float32 forces for us), ours under
``torch.no_grad()`` and ``torchfield.no_validation()``, one torch thread (numpy's elementwise
ops are single-threaded too). ``median_pair`` samples ours and the peer alternately; steps/s =
``B * chunk / seconds``, ``cost_ratio = ours_time / peer_time``. Gymnasium's single env is
reset when an episode ends (as a user loop would); its vector env step includes its auto-reset
bookkeeping (a ``np_random.uniform`` draw, boolean-mask writes) and the float32 observation copy.

Target: at batch 4096, RK4 steps cost at most 1.5x Gymnasium's vectorized Euler steps.

Usage::

    python -m bench.peers.gym_cartpole [--quick]      # prints the JSON
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from gymnasium.envs.classic_control.cartpole import CartPoleEnv, CartPoleVectorEnv  # noqa: E402

from bench.machine import CpuMeter, machine_info  # noqa: E402
from bench.timing import median_pair, median_time  # noqa: E402
from plants import CartPole  # noqa: E402
from torchfield import no_validation  # noqa: E402
from torchfield.integrators import RK4, Euler, Integrator  # noqa: E402

NAME = "cart-pole vs Gymnasium"
DT = 0.02
FORCE = 10.0
GYM_MODEL = {"M": 1.0, "m": 0.1, "l": 0.5, "g": 9.8, "force_limit": FORCE}
SWAP = [0, 2, 1, 3]  # Gymnasium (x, x_dot, theta, theta_dot) <-> ours (x, theta, x_dot, theta_dot)
TARGET = 1.5
TARGET_BATCH = 4096


# ---------------------------------------------------------------- building blocks


def make_plant(dtype: torch.dtype = torch.float32) -> CartPole:
    """Our plant configured as Gymnasium's, its constants built directly in ``dtype``.

    (Built in float32 then ``.double()``-ed, ``m = 0.1`` would carry float32 rounding.)
    """
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        return CartPole(**GYM_MODEL, pole="rod")
    finally:
        torch.set_default_dtype(previous)


def action_forces(actions: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Gymnasium's discrete actions ``(..., B)`` in {0, 1} as forces ``(..., B)`` in {-10, +10} N."""
    return torch.from_numpy(np.where(np.asarray(actions) == 1, FORCE, -FORCE)).to(dtype)


def to_ours(states: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Gymnasium-ordered ``(n, 4)`` states as our ``(n, 4)`` state: columns swapped, row-major like
    ``plant.initial_state`` (a column-major copy would change what the timed ops read)."""
    return torch.from_numpy(np.ascontiguousarray(states[:, SWAP])).to(dtype).contiguous()


def start_states(n: int, seed: int = 0, spread: float = 0.2) -> np.ndarray:
    """``(n, 4)`` float64 states in Gymnasium's order, drawn by its vector env's reset."""
    env = CartPoleVectorEnv(num_envs=n)
    env.reset(seed=seed, options={"low": -spread, "high": spread})
    return np.array(env.state.T, dtype=np.float64)


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` intra-op threads (``None``: leave as is)."""
    previous = torch.get_num_threads()
    if n is not None:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


# ---------------------------------------------------------------- trajectories


def gym_single_trajectory(starts: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gymnasium's single env from each start: float64 states and float32 observations, ``(steps + 1, n, 4)``.

    ``starts``: ``(n, 4)`` in Gymnasium's order; ``actions``: ``(steps, n)`` in {0, 1}.
    """
    env = CartPoleEnv()
    env.reset(seed=0)
    steps, n = actions.shape
    states = np.empty((steps + 1, n, 4))
    obs = np.empty((steps + 1, n, 4), dtype=np.float32)
    for i in range(n):
        env.state = starts[i].copy()
        states[0, i], obs[0, i] = env.state, env.state.astype(np.float32)
        for k in range(steps):
            env.steps_beyond_terminated = None  # termination ignored: silence its "step after done" warning
            obs[k + 1, i], *_ = env.step(int(actions[k, i]))
            states[k + 1, i] = env.state
    return states, obs


def gym_vector_trajectory(starts: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gymnasium's vector env from ``starts`` ``(n, 4)``; no auto-reset. Returns like :func:`gym_single_trajectory`."""
    steps, n = actions.shape
    env = CartPoleVectorEnv(num_envs=n, max_episode_steps=steps + 1)
    env.reset(seed=0)
    env.state = starts.T.copy()
    states = np.empty((steps + 1, n, 4))
    obs = np.empty((steps + 1, n, 4), dtype=np.float32)
    states[0], obs[0] = starts, starts.astype(np.float32)
    for k in range(steps):
        env.prev_done[:] = False  # no env is reset on this step, whatever the last one returned
        obs[k + 1], *_ = env.step(actions[k].astype(np.int64))
        states[k + 1] = env.state.T
    return states, obs


def our_trajectory(starts: np.ndarray, actions: np.ndarray, integrator: Integrator,
                   dtype: torch.dtype = torch.float64) -> np.ndarray:
    """Our plant from ``starts`` ``(n, 4)`` under ``actions`` ``(steps, n)``: ``(steps + 1, n, 4)`` float64,
    in Gymnasium's order."""
    plant = make_plant(dtype)
    y = to_ours(starts, dtype)
    forces = action_forces(actions, dtype)
    out = [y]
    with torch.no_grad():
        for force in forces:
            y = plant.step(y, force, dt=DT, method=integrator)
            out.append(y)
    return torch.stack(out).double().numpy()[:, :, SWAP]


def check_trajectories(steps: int = 50, n: int = 16, seed: int = 0, spread: float = 0.2) -> dict:
    """Max abs differences between the trajectories of both sides from the same starts and actions."""
    starts = start_states(n, seed, spread)
    actions = np.random.default_rng(seed).integers(0, 2, size=(steps, n))
    single, single_obs = gym_single_trajectory(starts, actions)
    vector, vector_obs = gym_vector_trajectory(starts, actions)
    ours64 = our_trajectory(starts, actions, Euler(), torch.float64)
    ours32 = our_trajectory(starts, actions, Euler(), torch.float32)
    rk4 = our_trajectory(starts, actions, RK4(), torch.float64)

    def diff(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.max(np.abs(a - b)))

    theta_limit = 12 * 2 * math.pi / 360
    out_of_bounds = (np.abs(single[:, :, 0]) > 2.4) | (np.abs(single[:, :, 2]) > theta_limit)
    check = {
        "integrator": "explicit Euler on both sides (Gymnasium kinematics_integrator='euler' = torchfield Euler)",
        "model": "uniform rod (Gymnasium's): M=1, m=0.1, l=0.5 (half-length), g=9.8, |F|=10, tau=0.02",
        "steps": steps, "trajectories": n,
        "starts": f"CartPoleVectorEnv.reset(seed={seed}, low=-{spread}, high={spread})",
        "actions": "uniform random 0/1 (Gymnasium) = -10/+10 N (ours)",
        "terminated_trajectories_kept_stepping": int(out_of_bounds.any(axis=0).sum()),
        "max_abs_state": float(np.max(np.abs(single))),
        "gym_single_vs_gym_vector_float64": diff(single, vector),
        "gym_vector_obs_vs_gym_single_obs_float32": diff(vector_obs, single_obs),
        "ours_euler_float64_vs_gym_state_float64": diff(ours64, single),
        "ours_euler_float64_vs_gym_vector_state_float64": diff(ours64, vector),
        "ours_euler_float32_vs_gym_state_float64": diff(ours32, single),
        "ours_euler_float32_vs_gym_obs_float32": diff(ours32, single_obs.astype(np.float64)),
        "gym_obs_float32_vs_gym_state_float64": diff(single_obs.astype(np.float64), single),
        "ours_rk4_vs_gym_euler_float64 (integrator difference, not an error)": diff(rk4, single),
        "tolerance_float64": 1e-12, "tolerance_float32": 1e-4,
    }
    check["equivalent"] = bool(
        check["gym_single_vs_gym_vector_float64"] <= 1e-12
        and check["ours_euler_float64_vs_gym_state_float64"] <= check["tolerance_float64"]
        and check["ours_euler_float64_vs_gym_vector_state_float64"] <= check["tolerance_float64"]
        and check["ours_euler_float32_vs_gym_state_float64"] <= check["tolerance_float32"]
    )
    return check


# ---------------------------------------------------------------- timed steps


def ours_chunk(batch: int, integrator: Integrator, actions: Sequence[np.ndarray],
               dtype: torch.dtype = torch.float32, *, compiled: bool = False) -> Callable[[], torch.Tensor]:
    """``len(actions)`` plant steps of a ``(batch, 4)`` state from a fixed start (call inside no_grad).

    ``compiled``: the step goes through ``torch.compile`` (compiled here, before any timing;
    the chunk's ``compile_s`` and ``max_abs_diff_vs_eager`` attributes record the cost and the check).
    """
    plant = make_plant(dtype)
    start = to_ours(start_states(batch), dtype)
    forces = [action_forces(a, dtype) for a in actions]

    def eager_step(y: torch.Tensor, force: torch.Tensor) -> torch.Tensor:
        return plant.step(y, force, dt=DT, method=integrator)

    step = eager_step
    compile_s, diff = None, None
    if compiled:
        torch._dynamo.reset()
        step = torch.compile(eager_step)
        t0 = time.perf_counter()
        out = step(start, forces[0])
        compile_s = time.perf_counter() - t0
        diff = float((out - eager_step(start, forces[0])).abs().max())

    def run_chunk() -> torch.Tensor:
        y = start
        for force in forces:
            y = step(y, force)
        return y

    run_chunk.compile_s, run_chunk.max_abs_diff_vs_eager = compile_s, diff
    return run_chunk


def gym_single_chunk(env: gymnasium.Env, actions: Sequence[int], resets: list[int]) -> Callable[[], None]:
    """``len(actions)`` steps of a single Gymnasium env, reset when an episode ends (counted in ``resets[0]``)."""
    env.reset(seed=0)

    def run_chunk() -> None:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
                resets[0] += 1

    return run_chunk


def gym_vector_chunk(env: CartPoleVectorEnv, actions: Sequence[np.ndarray]) -> Callable[[], None]:
    """``len(actions)`` steps of Gymnasium's vector env (auto-reset on, as shipped)."""
    env.reset(seed=0)

    def run_chunk() -> None:
        for a in actions:
            env.step(a)

    return run_chunk


def _row(case: str, batch: int, chunk: int, ours: Callable[[], object], peer: Callable[[], object], *,
         ours_label: str, peer_label: str, integrators: str, repeats: int, sample_s: float,
         target: float | None = None) -> dict:
    meter = CpuMeter()
    mark = meter.start()
    t_ours, t_peer = median_pair(ours, peer, repeats=repeats, target=sample_s)
    ratio = t_ours / t_peer
    return {
        "case": case, "batch": batch, "ours": ours_label, "peer": peer_label,
        "ours_steps_per_s": batch * chunk / t_ours, "peer_steps_per_s": batch * chunk / t_peer,
        "ours_us_per_step": 1e6 * t_ours / chunk, "peer_us_per_step": 1e6 * t_peer / chunk,
        "cost_ratio": ratio, "integrators": integrators, "target": target,
        "met": None if target is None else bool(ratio <= target),
        "foreign_cores": round(meter.foreign_cores(mark), 2),
    }


# ---------------------------------------------------------------- profile


def _top_level_aten(prof: object) -> list:
    """The aten ops a profile recorded that no other aten op called (what Python dispatched)."""
    events = [e for e in prof.events() if e.name.startswith("aten::")]
    return [e for e in events if e.cpu_parent is None or not e.cpu_parent.name.startswith("aten::")]


def profile_step(batch: int = TARGET_BATCH, steps: int = 20, sample_s: float = 0.05) -> dict:
    """Where one RK4 step of our plant at ``batch`` spends its time.

    Counts aten ops per step (torch.profiler, with input shapes to spot 0-dim scalar ops) and
    times the step, one derivative, the force clipping and the ``(B,) x 4 -> (B, 4)`` stack alone.
    """
    from torch.profiler import ProfilerActivity, profile

    plant = make_plant()
    y = to_ours(start_states(batch))
    force = action_forces(np.random.default_rng(0).integers(0, 2, batch))
    cols = [y[:, 2], y[:, 3], y[:, 0].clone(), y[:, 1].clone()]  # as in derivative: two views, two fresh
    rk4 = RK4()
    m, l = plant.m, plant.l
    one = cols[2][:1].clone()
    with torch.no_grad(), no_validation():
        times = {
            "rk4_step": median_time(lambda: plant.step(y, force, dt=DT, method=rk4), target=sample_s),
            "euler_step": median_time(lambda: plant.step(y, force, dt=DT, method="euler"), target=sample_s),
            "derivative": median_time(lambda: plant.derivative(y, force), target=sample_s),
            "force_clip_and_checks": median_time(lambda: plant.force(force, batch), target=sample_s),
            "stack_dim1": median_time(lambda: torch.stack(cols, dim=1), target=sample_s),
            "stack_dim0": median_time(lambda: torch.stack(cols, dim=0), target=sample_s),
            "one_mul_B": median_time(lambda: cols[2] * cols[3], target=sample_s),
            "one_mul_1": median_time(lambda: one * one, target=sample_s),
            "one_mul_0dim": median_time(lambda: m * l, target=sample_s),
            "pow2_B": median_time(lambda: cols[2] ** 2, target=sample_s),
            "sin_strided_column": median_time(lambda: torch.sin(y[:, 1]), target=sample_s),
            "sin_contiguous": median_time(lambda: torch.sin(cols[2]), target=sample_s),
        }
        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            for _ in range(steps):
                plant.step(y, force, dt=DT, method=rk4)
        with profile(activities=[ProfilerActivity.CPU]) as prof_derivative:
            for _ in range(steps):
                plant.derivative(y, force)
    top = _top_level_aten(prof)
    scalar = [e for e in top if e.name not in ("aten::stack", "aten::cat")  # (their tensor lists show as [])
              and e.input_shapes and all(s == [] for s in e.input_shapes if s is not None)]
    by_name: dict[str, list[float]] = {}
    for e in top:
        by_name.setdefault(e.name, []).append(e.cpu_time_total)
    per_op = sorted(((name, len(v) / steps, sum(v) / steps) for name, v in by_name.items()), key=lambda r: -r[2])
    us = {k: round(v * 1e6, 2) for k, v in times.items()}
    return {
        "batch": batch, "threads": torch.get_num_threads(), "us": us,
        "aten_ops_per_rk4_step": len(top) / steps,
        "aten_ops_per_derivative": len(_top_level_aten(prof_derivative)) / steps,
        "zero_dim_scalar_ops_per_rk4_step": len(scalar) / steps,
        "us_per_op": round(us["rk4_step"] / (len(top) / steps), 2),
        "derivative_share_of_rk4_step": round(4 * us["derivative"] / us["rk4_step"], 3),
        "stack_share_of_rk4_step": round(4 * us["stack_dim1"] / us["rk4_step"], 3),
        "force_share_of_rk4_step": round(4 * us["force_clip_and_checks"] / us["rk4_step"], 3),
        "top_ops_under_profiler (name, calls/step, us/step incl. profiler overhead)": [
            (name, round(calls, 2), round(t, 1)) for name, calls, t in per_op[:10]],
    }


def profile_notes(p: dict, peer_us_per_step: float | None = None, target: float = TARGET) -> list[str]:
    """Plain-language findings from :func:`profile_step` (``peer_us_per_step``: Gymnasium's vector step)."""
    us = p["us"]
    budget = []
    if peer_us_per_step is not None:
        allowed = target * peer_us_per_step
        budget = [f"budget: {target}x Gymnasium's {peer_us_per_step:.0f} us vector step allows {allowed:.0f} us "
                  f"per RK4 step, i.e. about {allowed / 4:.0f} us per derivative evaluation "
                  f"(now {us['derivative']:.0f} us)."]
    return budget + [
        f"profile (batch {p['batch']}, {p['threads']} thread): an RK4 step is {us['rk4_step']:.0f} us for "
        f"{p['aten_ops_per_rk4_step']:.0f} aten ops, {p['us_per_op']:.1f} us per op; one multiply of two "
        f"({p['batch']},) tensors costs {us['one_mul_B']:.1f} us and of two (1,) tensors {us['one_mul_1']:.1f} us, "
        "so the step is bound by fixed per-op cost (Python + dispatch + allocation), not arithmetic.",
        f"a standalone derivative call is {p['aten_ops_per_derivative']:.0f} ops ({us['derivative']:.0f} us), "
        "including the force check and clip and the constant coefficients, which a step prepares once "
        f"(`CartPole.held`) for its 4 stage evaluations; {p['zero_dim_scalar_ops_per_rk4_step']:.0f} 0-dim ops "
        "per step remain.",
        f"torch.stack(..., dim=1) assembling the (B, 4) derivative costs {us['stack_dim1']:.1f} us per stage; "
        f"sin on a strided state column {us['sin_strided_column']:.1f} us against {us['sin_contiguous']:.1f} us "
        "on a contiguous (B,).",
        f"our Euler step is {us['euler_step']:.0f} us; Gymnasium's Euler evaluates the formulas once in about "
        "30 numpy array ops, plus its termination and auto-reset bookkeeping.",
    ]


# ---------------------------------------------------------------- the benchmark


def run(quick: bool = False, batches: Sequence[int] = (1, TARGET_BATCH), *, chunk: int = 50,
        repeats: int | None = None, sample_s: float | None = None, threads: int | None = 1,
        profile: bool | None = None, check_steps: int = 50, check_states: int = 16, compiled: bool = True) -> dict:
    """Check equivalence, then time both sides at each batch size.

    ``batch == 1`` compares with Gymnasium's single env (unwrapped ``CartPoleEnv`` and
    ``gymnasium.make("CartPole-v1")``), larger batches with its ``CartPoleVectorEnv``
    (``make_vec(..., vectorization_mode="vector_entry_point")``). ``profile``: ``None`` profiles
    our RK4 step only when the target is missed, ``True`` always (at the largest batch).
    ``compiled`` adds a ``torch.compile`` RK4 row at batches from the target batch up.
    """
    repeats = repeats if repeats is not None else (3 if quick else 9)
    sample_s = sample_s if sample_s is not None else (0.02 if quick else 0.15)
    rng = np.random.default_rng(1)
    rows: list[dict] = []
    notes: list[str] = []
    with torch_threads(threads):
        check = check_trajectories(steps=check_steps, n=check_states)
        with torch.no_grad(), no_validation():
            for batch in batches:
                actions = [rng.integers(0, 2, size=batch).astype(np.int64) for _ in range(chunk)]
                timing = {"repeats": repeats, "sample_s": sample_s}
                rk4 = ours_chunk(batch, RK4(), actions)
                euler = ours_chunk(batch, Euler(), actions)
                if batch == 1:
                    scalar_actions = [int(a[0]) for a in actions]
                    resets = [0]
                    raw = gym_single_chunk(CartPoleEnv(), scalar_actions, resets)
                    made = gym_single_chunk(gymnasium.make("CartPole-v1"), scalar_actions, [0])
                    rows.append(_row("batch=1", 1, chunk, rk4, raw, ours_label="CartPole rod, float32, RK4",
                                     peer_label="CartPoleEnv (unwrapped), float64, Euler",
                                     integrators="RK4 (ours) vs Euler (gym)", **timing))
                    rows.append(_row("batch=1 (gym.make)", 1, chunk, rk4, made,
                                     ours_label="CartPole rod, float32, RK4",
                                     peer_label="gymnasium.make('CartPole-v1') (TimeLimit, OrderEnforcing, "
                                                "PassiveEnvChecker wrappers)",
                                     integrators="RK4 (ours) vs Euler (gym)", **timing))
                    rows.append(_row("batch=1 (equal work)", 1, chunk, euler, raw,
                                     ours_label="CartPole rod, float32, Euler",
                                     peer_label="CartPoleEnv (unwrapped), float64, Euler",
                                     integrators="Euler (ours) vs Euler (gym)", **timing))
                    resets[0], calls = 0, max(1, 2000 // chunk)  # untimed: how often the timed loop reset
                    for _ in range(calls):
                        raw()
                    rows[-3]["peer_resets_per_step"] = resets[0] / (calls * chunk)
                    continue
                env = gymnasium.make_vec("CartPole-v1", num_envs=batch, vectorization_mode="vector_entry_point")
                vec = gym_vector_chunk(env, actions)
                peer_label = f"{type(env).__name__} (make_vec vector_entry_point), float64, Euler"
                target = TARGET if batch >= TARGET_BATCH else None
                rows.append(_row(f"batch={batch}", batch, chunk, rk4, vec, ours_label="CartPole rod, float32, RK4",
                                 peer_label=peer_label, integrators="RK4 (ours) vs Euler (gym)", target=target,
                                 **timing))
                if compiled and batch >= TARGET_BATCH:
                    fused = ours_chunk(batch, RK4(), actions, compiled=True)
                    rows.append(_row(f"batch={batch} (RK4, torch.compile)", batch, chunk, fused, vec,
                                     ours_label="CartPole rod, float32, RK4 compiled", peer_label=peer_label,
                                     integrators="RK4 (ours) vs Euler (gym)", target=target, **timing))
                    rows[-1]["compile_s"] = round(fused.compile_s, 1)
                    rows[-1]["max_abs_diff_vs_eager"] = fused.max_abs_diff_vs_eager
                rows.append(_row(f"batch={batch} (equal work)", batch, chunk, euler, vec,
                                 ours_label="CartPole rod, float32, Euler", peer_label=peer_label,
                                 integrators="Euler (ours) vs Euler (gym)", **timing))
                rows.append(_row(f"batch={batch} (equal work, float64)", batch, chunk,
                                 ours_chunk(batch, Euler(), actions, torch.float64), vec,
                                 ours_label="CartPole rod, float64, Euler", peer_label=peer_label,
                                 integrators="Euler (ours) vs Euler (gym), both float64", **timing))
        missed = any(r["met"] is False for r in rows)
        prof = None
        if profile or (profile is None and missed):
            prof = profile_step(max(max(batches), 2), steps=5 if quick else 20, sample_s=min(sample_s, 0.05))
    notes += [
        "Integrators: Gymnasium integrates with explicit Euler (x from the old x_dot, then x_dot from the old "
        "acceleration: exactly s + tau f(s)); ours is timed with RK4 (4 derivative evaluations per step) and, "
        "for equal work, with Euler. RK4 is more accurate per step; the rows do not compare accuracy.",
        "Precision: Gymnasium steps float64 numpy state and returns float32 observations; ours is float32 "
        "unless marked float64.",
        "Gymnasium's vector step includes its auto-reset bookkeeping every step (a np_random.uniform draw, "
        "boolean-mask writes, reward/termination arrays) and a float32 copy of the observations; its single env "
        "is reset when an episode ends, and each step asserts action_space.contains(action).",
        "Batch 1 is per-call overhead on both sides: every torch op of our step costs its fixed dispatch "
        "time on a (1, 4) state, while Gymnasium's single env does its arithmetic on numpy scalars.",
        f"torch threads: {threads if threads is not None else torch.get_num_threads()} (numpy elementwise ops "
        "are single-threaded). Timings are medians of alternating samples; 'foreign_cores' is the CPU other "
        "processes used meanwhile (the machine may be shared, so absolute figures are provisional).",
    ]
    headline = [r for r in rows if r["target"] is not None]
    for r in headline:
        notes.append(f"target ({r['case']}): RK4 cost {r['cost_ratio']:.2f}x Gymnasium's vectorized Euler, "
                     f"target <= {r['target']}x: {'met' if r['met'] else 'missed'}")
    if prof is not None:
        peer = next((r["peer_us_per_step"] for r in headline), None)
        notes += profile_notes(prof, peer)
    return {
        "name": NAME, "check": check, "rows": rows, "notes": notes, "profile": prof,
        "config": {"quick": quick, "batches": list(batches), "chunk": chunk, "repeats": repeats,
                   "sample_s": sample_s, "dt": DT},
        "machine": machine_info(gymnasium=gymnasium.__version__, numpy=np.__version__),
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short run (well under 20 s)")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, TARGET_BATCH])
    parser.add_argument("--profile", action="store_true", help="profile our RK4 step even if the target is met")
    parser.add_argument("--threads", type=int, default=1, help="torch threads; 0 keeps torch's default")
    args = parser.parse_args(argv)
    result = run(quick=args.quick, batches=tuple(args.batches), profile=True if args.profile else None,
                 threads=args.threads or None)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
