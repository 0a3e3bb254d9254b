"""Bad values for the public calls added since the adversarial table was first written, built from
their signatures: each parameter is tried with what its annotation rules out (NaN and inf for a
float, a fraction for an int, a number for a string, the wrong kind for a tensor, ``None`` where
it is not optional, a string or a bool for a number), so that a new parameter is covered
without being listed by hand. Each surface gives one call that works; a bad value must be
refused naming its parameter, unless the surface says the value is legitimate and what its
result must then satisfy."""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from conftest import LinearFeedback
from torch import nn

from plants import CartPole, SimplestWalker, fixed_point
from plants.envs import CartPoleEnv, CartPoleVectorEnv, WalkerEnv, WalkerStrideEnv, WalkerVectorEnv
from torchfield import Gaussian, NeuralField
from torchfield.schedule import Stimulus, run
from torchfield.trace import MemoryTrace
from train import fit
from train.problems.fitness import stability_f1
from train.problems.problem import Problem, RolloutProblem
from train.problems.rollout import ClosedLoop


def _f1(states, actions, dt):
    return stability_f1(states, dt)


@dataclass
class Surface:
    """A public call: ``call(**arguments)``, the arguments of one call that works, the parameters
    to try (default: every one in ``signature``'s), and values that are legitimate for a parameter
    with what their result must satisfy."""

    call: Callable[..., Any]
    good: Callable[[], dict[str, Any]]
    signature: Callable[..., Any]
    allowed: dict[tuple[str, str], Callable[[Any], bool]] = field(default_factory=dict)
    huge: tuple[str, ...] = ()  # sizes tried at 10**12: refused, never a MemoryError or a hang
    skip: tuple[str, ...] = ()
    paths: bool = False  # a bad value may also be refused as a missing file, naming it


def _reset(env_type: type, **kwargs: Any) -> Any:
    return env_type().reset(**kwargs)


def _cart_step(action: Any) -> Any:
    env = CartPoleEnv()
    env.reset(seed=0)
    return env.step(action)


def _walker_step(action: Any) -> Any:
    env = WalkerEnv()
    env.reset(seed=0)
    return env.step(action)


def _fixed(walker: Any, guess: Any, **kwargs: Any) -> Any:
    return fixed_point(walker, guess, **kwargs)


def _board(start: int) -> Any:
    import tempfile

    from train.runs.tensorboard_log import TensorBoardLog

    with tempfile.TemporaryDirectory() as folder:
        log = TensorBoardLog(folder, start=start)
        log.close()
        return log


def _board_signature(start: int = 0) -> None:
    """The parameter of :class:`train.runs.tensorboard_log.TensorBoardLog` tried here (its folder is the run's)."""


def _problem() -> RolloutProblem:
    return RolloutProblem(ClosedLoop(LinearFeedback(), CartPole(), t_end=0.1, dt=0.025),
                          torch.tensor([[0.0, 0.3, 0.0, 0.0]]), _f1)


def _ray(**kwargs: Any) -> Any:
    """:class:`train.runs.distributed.RayEvaluation`, opened and closed (every bad value is refused
    before Ray starts)."""
    from train.runs.distributed import RayEvaluation

    with RayEvaluation(**kwargs) as problem:
        return problem


def _ray_signature(problem: Problem, *, workers: int | None = None, address: str | None = None,
                   start_timeout: float = 30.0) -> None:
    """The parameters of :class:`train.runs.distributed.RayEvaluation`."""


def _distributed(**kwargs: Any) -> Any:
    from train.runs.distributed import distributed

    with distributed(**kwargs) as problem:
        return problem


def _distributed_signature(problem: Problem, *, workers: int | None = None, address: str | None = None) -> None:
    """The parameters of :func:`train.runs.distributed.distributed`."""


def _evotorch(**kwargs: Any) -> Any:
    from train.problems.evotorch_problem import EvoTorchProblem

    return EvoTorchProblem(**kwargs)


def _evotorch_signature(problem: Problem, *, center: torch.Tensor | None = None, radius: float = 1.0,
                        dtype: torch.dtype | None = None, seed: int | None = None) -> None:
    """The parameters of :class:`train.problems.evotorch_problem.EvoTorchProblem` (imported when a case runs:
    the adapter needs the evotorch extra)."""


def _gym(**kwargs: Any) -> Any:
    from train.problems.gym_problem import GymProblem

    return GymProblem(**kwargs)


def _gym_good() -> dict[str, Any]:
    from train.pendulum.experiments import make_env, pendulum_controller

    return {"controller": pendulum_controller(3), "make_env": make_env, "episodes": 1, "max_steps": 2, "seed": 0}


def _gym_signature(controller: nn.Module, make_env: Callable[[], object], *, episodes: int = 4,
                   max_steps: int = 200, seed: int = 0) -> None:
    """The parameters of :class:`train.problems.gym_problem.GymProblem` tried here (``space`` and ``features``
    take objects of their own kinds; gymnasium is imported when a case runs)."""


def _dft_small() -> Any:
    from torchfield import dft

    return dft.Architecture([dft.GaussStimulus1D("s", size=[1, 10], sigma=2.0, amplitude=5.0, position=4.0),
                             dft.NeuralField("u", size=[1, 10], tau=10.0, h=-5.0, beta=4.0),
                             dft.GaussKernel1D("k", size=[1, 10], sigma=2.0, amplitude=3.0)],
                            {"u": [("s", ""), ("k", "")], "k": [("u", "output")]})


def _dft_run(**kwargs: Any) -> Any:
    return _dft_small().run(**kwargs)


def _dft_run_signature(steps: int, record: list | None = None, *, batch: int | None = None,
                       overrides: dict | None = None, changes: dict | None = None, stacked: bool = True) -> None:
    """The parameters of :meth:`torchfield.dft.Architecture.run` tried here."""


def _dft_load(**kwargs: Any) -> Any:
    from torchfield import dft

    return dft.load(**kwargs)


def _dft_load_signature(source: dict, *, dtype: torch.dtype | None = None) -> None:
    """The parameters of :func:`torchfield.dft.load` (a parsed file)."""


def _dft_field(**kwargs: Any) -> Any:
    from torchfield import dft

    return dft.NeuralField(**kwargs)


def _dft_field_signature(label: str, size: list, tau: float = 10.0, h: float = -5.0, beta: float = 4.0) -> None:
    """cosivina's parameters of :class:`torchfield.dft.NeuralField`, given as keywords."""


def _nan_multipliers(result: Any) -> bool:
    return not bool(torch.isfinite(result.multipliers).any())


SURFACES: dict[str, Surface] = {
    "CartPoleEnv": Surface(CartPoleEnv, lambda: {}, CartPoleEnv),
    "CartPoleVectorEnv": Surface(CartPoleVectorEnv, lambda: {"num_envs": 2}, CartPoleVectorEnv,
                                 huge=("num_envs",), skip=("device",)),
    "WalkerEnv": Surface(WalkerEnv, lambda: {}, WalkerEnv),
    "WalkerStrideEnv": Surface(WalkerStrideEnv, lambda: {}, WalkerStrideEnv),
    "WalkerVectorEnv": Surface(WalkerVectorEnv, lambda: {"num_envs": 2}, WalkerVectorEnv,
                               huge=("num_envs",), skip=("device",)),
    "CartPoleEnv.reset": Surface(lambda **kw: _reset(CartPoleEnv, **kw), lambda: {"seed": 0}, CartPoleEnv.reset),
    "WalkerEnv.reset": Surface(lambda **kw: _reset(WalkerEnv, **kw), lambda: {"seed": 0}, WalkerEnv.reset),
    "CartPoleEnv.step": Surface(_cart_step, lambda: {"action": np.zeros(1, dtype=np.float32)}, CartPoleEnv.step),
    "WalkerEnv.step": Surface(_walker_step, lambda: {"action": np.zeros(1, dtype=np.float32)}, WalkerEnv.step),
    "MemoryTrace": Surface(MemoryTrace, lambda: {"shape": 9, "tau_build": 0.1, "tau_decay": 1.0}, MemoryTrace,
                           allowed={("tau_decay", "inf"): lambda trace: isinstance(trace, MemoryTrace)},
                           skip=("device", "dtype", "kernel")),
    "fixed_point": Surface(_fixed, lambda: {"walker": SimplestWalker(), "guess": torch.tensor([[0.2, -0.2]])},
                           fixed_point, allowed={("guess", "nan"): _nan_multipliers}),
    "schedule.run": Surface(run, lambda: {"field": NeuralField(9, Gaussian(1.0, 1.0, radius=2), tau=0.1),
                                          "u0": torch.zeros(2, 9), "schedule": Stimulus(1.0, [(0.0, 0.05)]),
                                          "t_end": 0.1, "dt": 0.01}, run,
                            allowed={("u0", "nan"): lambda h: not bool(torch.isfinite(h.final).any())},
                            skip=("generator",)),
    "NeuralField": Surface(NeuralField, lambda: {"shape": 9, "kernel": Gaussian(1.0, 1.0, radius=2), "noise": 0.1},
                           NeuralField, skip=("device", "dtype", "noise_kernel", "activation")),
    "Stimulus": Surface(Stimulus, lambda: {"pattern": 1.0, "intervals": [(0.0, 0.5)]}, Stimulus),
    "TensorBoardLog.start": Surface(lambda start, tmp=None: _board(start), lambda: {"start": 0}, _board_signature),
    "fit": Surface(fit, lambda: {"rollout": ClosedLoop(LinearFeedback(), CartPole(), t_end=0.2, dt=0.025),
                                 "starts": torch.tensor([[0.0, 0.3, 0.0, 0.0]]), "fitness": _f1,
                                 "generations": 1, "population": 4}, fit,
                   huge=("population",), skip=("out",)),
    "RayEvaluation": Surface(_ray, lambda: {"problem": _problem(), "workers": 1}, _ray_signature, huge=("workers",)),
    "distributed": Surface(_distributed, lambda: {"problem": _problem(), "workers": 1}, _distributed_signature,
                           huge=("workers",)),
    "GymProblem": Surface(_gym, _gym_good, _gym_signature, huge=("episodes", "max_steps")),
    "dft.Architecture.run": Surface(_dft_run, lambda: {"steps": 3, "batch": 2, "overrides": {"u.h": -4.0}},
                                    _dft_run_signature, huge=("steps", "batch")),
    "dft.load": Surface(_dft_load, lambda: {"source": __import__("torchfield.dft", fromlist=["to_dict"]).to_dict(
        _dft_small())}, _dft_load_signature, paths=True),
    "dft.NeuralField": Surface(_dft_field, lambda: {"label": "u", "size": [1, 10], "tau": 10.0, "h": -5.0, "beta": 4.0},
                               _dft_field_signature, allowed={("label", "bogus"): lambda e: e.label == "bogus"}),
    "EvoTorchProblem": Surface(_evotorch, lambda: {"problem": _problem(), "center": torch.zeros(4), "seed": 0},
                               _evotorch_signature),
}


def _bad(annotation: str, good: Any, huge: bool) -> list[tuple[str, Callable[[Any], Any]]]:
    """What ``annotation`` (as written) rules out: ``(label, make)``, ``make(good)`` the bad value,
    made from the call's own good value (in its dtype) when the case runs."""
    text = annotation.replace("typing.", "")
    head = text.split(" |")[0]
    out: list[tuple[str, Callable[[Any], Any]]] = []
    if isinstance(good, torch.Tensor):
        out += [("nan", lambda g: torch.full_like(g, math.nan)),
                ("wrong-shape", lambda g: g.reshape(-1)[:1].reshape(1, 1, 1)), ("list", lambda g: g.tolist())]
    elif isinstance(good, np.ndarray):
        out += [("nan", lambda g: np.full_like(g, np.nan)), ("wrong-shape", lambda g: np.zeros((2, 3), dtype=g.dtype)),
                ("complex", lambda g: g.astype(np.complex64) + 1j), ("str", lambda g: "0.0")]
    elif "float" in text:
        out += [("nan", lambda g: math.nan), ("inf", lambda g: math.inf), ("str", lambda g: "1.0"),
                ("bool", lambda g: True)]
    elif head == "int":
        out += [("fraction", lambda g: 1.5), ("bool", lambda g: True), ("str", lambda g: "3"),
                ("negative", lambda g: -1)]
        if huge:
            out.append(("huge", lambda g: 10**12))
    elif head == "bool":
        out += [("int", lambda g: 1), ("str", lambda g: "yes")]
    elif head == "str":
        out += [("number", lambda g: 3), ("bogus", lambda g: "bogus")]
    elif text.startswith(("Callable", "nn.Module", "Plant", "SimplestWalker", "NeuralField", "dict", "Problem")):
        out += [("number", lambda g: 3), ("str", lambda g: "x")]
    if "None" not in text and good is not None:
        out.append(("none", lambda g: None))
    return out


def surface_calls() -> list[tuple[str, str, str, Callable[[], Any], Callable[[Any], bool] | None, bool]]:
    """``(id, parameter, label, call, allowed, paths)`` for every bad value of every surface."""
    calls = []
    for name, surface in SURFACES.items():
        parameters = inspect.signature(surface.signature).parameters
        good = surface.good()
        for parameter in parameters.values():
            if parameter.name in ("self", *surface.skip) or parameter.kind in (parameter.VAR_POSITIONAL,
                                                                                 parameter.VAR_KEYWORD):
                continue
            value = good.get(parameter.name, parameter.default)
            if value is inspect.Parameter.empty:
                continue
            annotation = parameter.annotation if parameter.annotation is not inspect.Parameter.empty else ""
            for label, make in _bad(str(annotation), value, parameter.name in surface.huge):
                def call(surface=surface, key=parameter.name, make=make, default=parameter.default):
                    arguments = surface.good()
                    arguments[key] = make(arguments.get(key, default))
                    return surface.call(**arguments)

                calls.append((f"{name}:{parameter.name}={label}", parameter.name, label, call,
                              surface.allowed.get((parameter.name, label)), surface.paths))
    return calls
