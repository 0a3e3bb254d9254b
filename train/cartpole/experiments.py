"""The chapter-3 experiments as functions: evaluate, simulate, compare, robustness, goal, evolve, bptt.

The command line is ``python -m train.cartpole`` (``__main__.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from torch import nn

from plants import CartPole, wrap_angle
from plants.cartpole import DT, TRACK
from plants.hybrid import grid_steps
from torchfield import no_validation
from torchfield.validation import check_finite

from ..problems.problem import Evaluation, Problem
from ..problems.rollout import ClosedLoop
from ..runs.checkpoint import load_checkpoint, save_weights
from ..runs.distributed import on_workers, workers_for
from ..runs.report import write_json
from ..runs.runner import run
from ..search.bptt import BPTT
from ..search.evolution import Evolution
from ..search.haea import HAEA
from ..search.simple_ea import SimpleEA
from .controllers import CONTROLLERS, TRACKING_GAINS, AngleWrapped, evolvable, robust, tracking, trainable
from .metrics import run_metrics, settle_time, upright
from .problem import (
    FIELD_KERNELS,
    cartpole_problem,
    f1_to_goal,
    pole_starts,
    start_states,
    training_plants,
    upright_on_track,
)
from .rnn import FuzzyRNN, TwoExperts

PARAMS = Path(__file__).parent / "params"
POSITIONING_STARTS = [(0.0, 0.0, 0.0, 0.0), (-2.0, 0.2, 0.0, 0.0), (1.0, -0.2, 0.0, 0.0), (4.0, 0.0, 0.0, 0.0)]
GOAL = 2.0
RNN_WEIGHTS = ("mask", "w_rec", "w_in")
EVOLVED = ("field", "robust", "tracking", "rnn", "rnn-positioning")
FROM_PARAMS = ("evolved", "bptt", "rnn", "robust", "tracking")  # controllers built from a shipped params/<name>.pt
COMPILE_FROM = 20  # generations; below, compiling a population's chunk (about 45 s, once) costs more than it saves


def experts(x_goal: float = GOAL, seed: int = 0) -> TwoExperts:
    """The shipped stability expert (frozen) and a positioning expert (shipped if available),
    which sees the position error and the cart's velocity (fuzzy widths 2 m and 1 m/s)."""
    stability = FuzzyRNN(seed=0)
    stability.load_state_dict(torch.load(PARAMS / "rnn.pt", weights_only=True))
    stability.requires_grad_(False)
    positioning = FuzzyRNN(seed=seed + 1, error_width=2.0, velocity_width=1.0)
    if (PARAMS / "rnn_positioning.pt").exists():
        positioning.load_state_dict(torch.load(PARAMS / "rnn_positioning.pt", weights_only=True))
    return TwoExperts(stability, positioning, x_goal)


def rollout(controller: nn.Module, plant: CartPole, start: torch.Tensor,
            t_end: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(states (T + 1, N, 4), actions (T, N))`` of the closed loop from ``start`` ``(N, 4)``, no gradients."""
    check_finite(start, "start", always=True, fix="start from finite states (x, theta, x_dot, theta_dot)")
    loop = ClosedLoop(controller, plant, t_end=t_end, dt=DT)
    with torch.no_grad(), no_validation():  # checked once here, not at every step
        return loop(start)


def train_bptt(iterations: int, lr: float, seed: int, out: Path, resume: bool, t_end: float,
               progress: bool = True, truncate: int | None = 40, overwrite: bool = False, coder: str = "hard",
               starts: str = "thesis") -> dict:
    """Adam through the rollout (plant, fields, surrogate gradients) on -F1 from ``starts``.

    ``coder="hard"`` is the chapter's one-hot code, which passes no gradient from the plant's
    state to the force, so backprop sees the loop as open; ``"soft"`` codes the same value as a
    Gaussian bump, which does (:mod:`train.cartpole.gradients` measures both). Gradients
    through long rollouts explode (norms of 1e14 at 10 s); truncated BPTT (``truncate`` steps,
    1 s by default) keeps them usable.
    """
    from .gradients import controller as bptt_controller

    controller = bptt_controller(coder, seed=seed)
    problem = cartpole_problem(controller, start_states(starts), t_end=t_end, truncate=truncate)
    trainer = BPTT(problem, lr=lr)
    config = {"experiment": "cartpole-bptt", "lr": lr, "seed": seed, "t_end": t_end, "truncate": truncate}
    if coder != "hard" or starts != "thesis":
        config.update(coder=coder, starts=starts)
    target = out / "bptt.pt"
    result = run(trainer, generations=iterations, out=out, config=config, resume=resume, overwrite=overwrite,
                 progress=progress, finish=_keep_best(problem, controller, target))
    seconds = sum(h["seconds"] for h in result["log"])
    return {"iterations": result["generation"], "best_f1": result["best"], "params": str(target),
            "train_seconds": seconds, "interrupted": result["interrupted"]}


def _keep_best(problem, module: nn.Module, target: Path):
    """The runner's ``finish``: load the best vector found into ``module`` and save its parameters."""

    def finish(result: dict) -> None:
        if result["best_vector"] is not None:
            problem.space.set(result["best_vector"])
        save_weights(target, module.state_dict())

    return finish


def _evolved(controller_name: str, starts: str, t_end: float, compiled: bool, on: list[CartPole],
             seed: int) -> tuple[nn.Module, Problem]:
    """The controller :func:`evolve` tunes and its problem."""
    if controller_name in ("field", "robust"):
        controller = evolvable(seed=seed, periodic=controller_name == "robust")
        return controller, cartpole_problem(controller, start_states(starts), t_end=t_end, compiled=compiled,
                                            plants=on)
    if controller_name == "tracking":
        controller = tracking(seed=seed)  # from the robust kernels; the cart's weights and gains start small
        controller.stabiliser.load_state_dict(torch.load(PARAMS / "robust.pt", weights_only=True))
        tuned = [*TRACKING_GAINS, *(f"stabiliser.{n}" for n in [*FIELD_KERNELS, "coder.weights"])]
        return controller, cartpole_problem(controller, start_states(starts), t_end=t_end, tuned=tuned,
                                            fitness=upright_on_track(), compiled=compiled, plants=on,
                                            log=TRACKING_GAINS)
    if controller_name == "rnn":
        controller = FuzzyRNN(seed=0)
        return controller, cartpole_problem(controller, start_states(starts), t_end=t_end, tuned=RNN_WEIGHTS,
                                            compiled=compiled, plants=on)
    if controller_name == "rnn-positioning":
        controller = experts(seed=seed)
        return controller, cartpole_problem(controller, torch.tensor(POSITIONING_STARTS), t_end=t_end,
                                            tuned=[f"positioning.{n}" for n in RNN_WEIGHTS],
                                            fitness=f1_to_goal(GOAL), compiled=compiled, plants=on)
    raise ValueError(f"`controller_name` must be one of {', '.join(EVOLVED)}, got {controller_name!r}")


def evolve(generations: int, population: int, seed: int, out: Path, resume: bool, t_end: float,
           progress: bool = True, starts: str = "thesis", controller_name: str = "field",
           overwrite: bool = False, compiled: bool | None = None, plants: str = "nominal") -> dict:
    """Evolve on F1: the field's input and recurrence arrays (HAEA: Gaussian mutations, sigma 0.3,
    plus blend), or the RNN's mask, recurrent and input weights (the thesis's simple EA).

    ``compiled``: evaluate each generation as one stack of rollouts in compiled chunks (about
    10x faster a generation; the chunk is compiled once a population size, about 45 s, and kept
    in the persistent cache); ``None`` compiles from :data:`COMPILE_FROM` generations on.

    ``plants``: ``"nominal"`` (the thesis's) or ``"randomised"`` (it and 4 with pole mass and
    length drawn within +-25%, :func:`~train.cartpole.problem.training_plants`): every start runs
    on each, and the fitness is the mean.

    ``controller_name``: ``"field"``, ``"robust"`` (the field reading the pole angle wrapped),
    ``"tracking"`` (the ``robust`` field whose code carries the cart too, under a planning
    layer with learned gains, evolved from
    the shipped ``robust`` kernels to keep the pole up while the cart stays within
    :data:`~train.cartpole.controllers.TRACK`, :func:`~train.cartpole.problem.upright_on_track`),
    ``"rnn"`` (the stability expert) or ``"rnn-positioning"``
    (the positioning expert, evolved from :data:`POSITIONING_STARTS` toward :data:`GOAL` with the
    shipped stability expert fixed; ``starts`` does not apply to it).
    """
    # a resumed run keeps the path it started on, so that it ends where it would have; a run from
    # before the choice existed recorded none, and ran eagerly
    recorded = _recorded_choice(out, "compiled") if resume else None
    if compiled is None:
        compiled = bool(recorded) if resume else generations >= COMPILE_FROM
    controller, problem = _evolved(controller_name, starts, t_end, compiled, training_plants(plants, seed=seed),
                                   seed)
    search = HAEA if controller_name in ("field", "robust", "tracking") else SimpleEA
    trainer = Evolution(on_workers(problem), search.around(problem.space, population=population, sigma=0.3,
                                                           seed=seed))
    config = {"experiment": "cartpole-evolve", "population": population, "seed": seed, "t_end": t_end,
              "starts": starts, "controller": controller_name}
    if plants != "nominal":  # a run from before the choice existed ran on the nominal plant
        config["plants"] = plants
    if not resume or compiled or recorded is not None:  # a resumed old run's config must still match
        config["compiled"] = compiled
    saved = {"field": (controller, "evolved.pt"), "robust": (controller, "robust.pt"),
             "tracking": (controller, "tracking.pt"),
             "rnn": (controller, "rnn.pt")}
    module, name = saved.get(controller_name) or (controller.positioning, "rnn_positioning.pt")
    result = run(trainer, generations=generations, out=out, config=config, resume=resume, overwrite=overwrite,
                 progress=progress, finish=_keep_best(problem, module, out / name))
    score = "best_upright_on_track" if controller_name == "tracking" else "best_f1"
    return {"generations": result["generation"], score: result["best"], "params": str(out / name),
            "interrupted": result["interrupted"]}


def _recorded_choice(out: Path, key: str):
    """``key`` of the configuration the run in ``out`` recorded, ``None`` where it recorded none
    (or there is no checkpoint, which the runner then refuses to resume)."""
    path = Path(out) / "checkpoint.pt"
    return load_checkpoint(path).get("config", {}).get(key) if path.is_file() else None


def goal(name: str, x_goal: float, t_end: float = 10.0, tol: float = 0.1) -> dict:
    """The goal task for one controller from rest at x = 0 (pole up).

    ``arrival_time``: the first time from which ``|x - x_goal| < tol`` and ``|theta| < tol``
    hold to the end (``None`` if they do not hold at the end).
    """
    from .goal import GoalSeeking

    if not math.isfinite(x_goal):
        raise ValueError(f"`x_goal` must be a finite position (m), got {x_goal}")
    plant = CartPole()
    # the two-expert RNN seeks the goal by itself; every other stabiliser gets the planning layer
    if name == "rnn-experts":
        controller = experts(x_goal)
    elif name == "tracking":  # its own planning layer, pointed at the goal
        controller = load_controller(name)
        controller.x_goal = float(x_goal)
    else:
        controller = GoalSeeking(load_controller(name), x_goal)
    states, actions = rollout(controller, plant, torch.zeros(1, 4), t_end)
    s = states[:, 0]
    arrived = ((s[:, 0] - x_goal).abs() < tol) & upright(s[:, 1], tol)
    return {"controller": name, "x_goal": x_goal, "t_end": t_end, "arrival_time": settle_time(arrived, DT),
            "final_x_error": float((s[-1, 0] - x_goal).abs()), "max_abs_theta": float(wrap_angle(s[:, 1]).abs().max()),
            "integral_force2": float((actions[:, 0].clamp(-plant.force_limit, plant.force_limit) ** 2).sum() * DT)}


def available() -> list[str]:
    """Controllers that can run now: the built ones, and those whose tuned parameters are shipped."""
    shipped = [n for n in FROM_PARAMS if (PARAMS / f"{n}.pt").exists()]
    return sorted(CONTROLLERS) + ["rnn-random"] + shipped


def load_controller(name: str, wrap_angle: bool = False, given: Mapping[str, nn.Module] | None = None) -> nn.Module:
    """A controller by name; ``evolved`` is the evolvable architecture with the shipped kernels.

    ``wrap_angle``: the controller reads the pole angle wrapped into ``[-pi, pi]``
    (:class:`~train.cartpole.controllers.AngleWrapped`; ``robust`` and ``tracking`` always do).
    ``given``: controllers of the caller's own (a baseline, say), found by name before the library's.
    """
    if given is not None and (not isinstance(given, Mapping) or not all(
            isinstance(v, nn.Module) and callable(getattr(v, "act", None))
            and callable(getattr(v, "initial_state", None)) for v in given.values())):
        raise TypeError(f"`given` must map names to controllers (nn.Modules with initial_state(n) and "
                        f"act(state, observation)), such as {{'mine': direct()}}, got {given!r}")
    if name not in (given or {}) and name not in (*CONTROLLERS, "rnn-random", *FROM_PARAMS):
        raise ValueError(f"unknown controller {name!r}: pass one of {', '.join(available())}, "
                         f"or a name in `given`{' (' + ', '.join(map(repr, given)) + ')' if given else ''}")
    controller = given[name] if given and name in given else _load(name)
    return AngleWrapped(controller) if wrap_angle else controller


def _load(name: str) -> nn.Module:
    if name == "rnn-random":
        return FuzzyRNN(seed=0)
    if name == "rnn":
        controller = FuzzyRNN(seed=0)
        controller.load_state_dict(torch.load(PARAMS / "rnn.pt", weights_only=True))
        return controller
    if name in ("evolved", "bptt", "robust", "tracking"):
        builder = {"evolved": evolvable, "bptt": trainable, "robust": robust, "tracking": tracking}[name]
        controller = builder()
        controller.load_state_dict(torch.load(PARAMS / f"{name}.pt", weights_only=True))
        return controller
    return CONTROLLERS[name]()


def evaluate(name: str, theta0: float, omega0: float = 0.0, x0: float = 0.0, t_end: float = 10.0,
             wrap_angle: bool = False, given: Mapping[str, nn.Module] | None = None) -> dict:
    """The metrics (:func:`~train.cartpole.metrics.run_metrics`) of controller ``name`` (one of the
    library's, or of ``given``) from one start."""
    plant = CartPole()
    controller = load_controller(name, wrap_angle, given)
    states, actions = rollout(controller, plant, torch.tensor([[x0, theta0, 0.0, omega0]]), t_end)
    forces = actions[:, 0].clamp(-plant.force_limit, plant.force_limit)  # what the plant applied
    return {"controller": name, "theta0": theta0, "omega0": omega0, "x0": x0, "t_end": t_end,
            "wrap_angle": wrap_angle, **run_metrics(states[:, 0], forces, DT)}


def simulate(name: str, theta0: float, t_end: float, wrap_angle: bool = False) -> dict:
    """One recorded run: states, forces, and the input and processing layers at each step."""
    controller = load_controller(name, wrap_angle)
    plant = CartPole()
    steps = grid_steps(t_end, DT)
    x = torch.tensor([[0.0, theta0, 0.0, 0.0]])
    c = controller.initial_state(1)
    states, forces, inputs, rates = [x[0]], [], [], []
    with torch.no_grad(), no_validation():
        for _ in range(steps):
            out = controller.act(c, x)
            x = plant.step(x, out.action, dt=DT)
            c = out.state
            states.append(x[0])
            forces.append(out.action.clamp(-plant.force_limit, plant.force_limit)[0])
            inputs.append(out.input[0])
            rates.append(out.rates[0])
    states_t, forces_t = torch.stack(states), torch.stack(forces)
    return {"name": name, "theta0": theta0, "t": (torch.arange(steps + 1) * DT).numpy(),
            "states": states_t.numpy(), "inputs": torch.stack(inputs).numpy(), "rates": torch.stack(rates).numpy(),
            "metrics": run_metrics(states_t, forces_t, DT)}


def compare(out: Path, t_end: float = 10.0, controllers: list[str] | None = None, wrap_angle: bool = False) -> dict:
    """Every controller from theta0 = pi/6, pi/3 and pi: a JSON table and the figures.

    ``wrap_angle``: every controller reads the pole angle wrapped (:func:`load_controller`).
    """
    from . import figures

    names = controllers or [n for n in available() if n != "evolvable"]
    starts = (math.pi / 6, math.pi / 3, math.pi)
    out.mkdir(parents=True, exist_ok=True)
    runs = {name: [simulate(name, theta0, t_end, wrap_angle) for theta0 in starts] for name in names}
    table = {name: [{"theta0": r["theta0"], **r["metrics"]} for r in rs] for name, rs in runs.items()}
    write_json(out / "compare.json", table, indent=2)
    three = {n: runs[n][0] for n in ("direct", "handtuned", "evolved") if n in runs}
    figures.traces(three or {n: rs[0] for n, rs in runs.items()}, out / "fig3-5_traces.png",
                   "From theta0 = pi/6: pole angle, angular velocity and cart velocity")
    probe = runs["handtuned"][0] if "handtuned" in runs else next(iter(runs.values()))[0]
    cells = torch.linspace(-1, 1, probe["inputs"].shape[1]).numpy()
    t = probe["t"][1:]
    figures.activity(t, cells, probe["inputs"], out / "fig3-7_input_layer.png",
                     f"{probe['name']}: input layer (theta + 0.5 omega, coded)", "activity")
    figures.activity(t, cells, probe["rates"], out / "fig3-8_processing_layer.png",
                     f"{probe['name']}: processing layer firing f(u)", "firing")
    if "rnn-random" in runs:
        figures.traces({"rnn-random": runs["rnn-random"][0]}, out / "fig3-2_rnn_untrained.png",
                       "Untrained (random) RNN from theta0 = pi/6")
    if "rnn" in runs:
        figures.traces({"rnn": runs["rnn"][0]}, out / "fig3-3_rnn_trained.png", "Evolved RNN from theta0 = pi/6")
    if "tracking" in runs:
        figures.on_track({n: runs[n] for n in ("evolved", "tracking") if n in runs}, out / "track.png", TRACK)
    figures.states_grid(runs, out / "fig3-9_states.png")
    best = max(runs, key=lambda n: runs[n][-1]["metrics"]["f1"])
    figures.strip(runs[best][-1], out / "pole_strip.png")
    return table


class HeldUp(Problem):
    """Whether each controller holds each plant's pole up, for a batch of rows
    ``(controller, plant, x, theta, x_dot, theta_dot)`` ``(P, 6)`` (the first two are indices into
    ``controllers`` and ``plants``): fitness 0 where it does not, 1 where ``|theta| < 0.1`` rad
    (wrapped) throughout the final 2 s, 2 where the cart also stays within ``|x| <= TRACK``
    throughout the run. The rows of one controller and plant run as one batch; each row runs on
    its own, so the batch can be split (Ray workers evaluate the rows as they evaluate a population).
    """

    dim = 6

    def __init__(self, controllers: Sequence[nn.Module], plants: Sequence[CartPole], t_end: float) -> None:
        self.controllers, self.plants, self.t_end = list(controllers), list(plants), t_end

    def evaluate(self, population: torch.Tensor) -> Evaluation:
        if not isinstance(population, torch.Tensor) or population.ndim != 2 or population.shape[1] != self.dim:
            raise ValueError(f"`population` must be (P, 6) rows (controller, plant, x, theta, x_dot, theta_dot), "
                             f"got {tuple(population.shape) if isinstance(population, torch.Tensor) else population!r}")
        keys = population[:, :2]
        # a row's first two entries index the lists: -1 or 0.7 would pick a controller silently
        sizes = keys.new_tensor([len(self.controllers), len(self.plants)])
        bad = ~((keys == keys.round()) & (keys >= 0) & (keys < sizes)).all(dim=1)
        if bool(bad.any()):
            raise ValueError(f"`population`'s first two columns must be whole indices into the "
                             f"{len(self.controllers)} controllers and {len(self.plants)} plants, "
                             f"got rows starting {keys[bad][:3].tolist()}")
        keys = keys.long()
        score = population.new_zeros(population.shape[0])
        for c, p in torch.unique(keys, dim=0).tolist():
            rows = (keys[:, 0] == c) & (keys[:, 1] == p)
            states, _ = rollout(self.controllers[c], self.plants[p], population[rows, 2:], self.t_end)
            up = upright(states[-round(2.0 / DT):, :, 1], 0.1).all(dim=0)
            kept = up & (states[:, :, 0].abs().amax(dim=0) <= TRACK)
            score[rows] = up.to(score.dtype) + kept.to(score.dtype)
        return Evaluation(score, torch.zeros_like(score, dtype=torch.bool))


def robustness(names: list[str], *, t_end: float = 10.0, thetas: int = 12, omegas: int = 5,
               wrap_angle: bool = False, figure: Path | None = None,
               given: Mapping[str, nn.Module] | None = None) -> dict:
    """Success rate over a grid of starts (theta0 over (-pi, pi], omega0 over [-2, 2]) for the
    nominal plant and with pole mass and length each at +-20%.

    Success: the pole is up, ``|theta| < 0.1`` rad (wrapped), throughout the final 2 s. All
    starts of one plant variant run as one batch (:class:`HeldUp`, split over the Ray workers of
    :func:`train.runs.distributed.evaluate_on`). ``success_on_track`` counts a success only if the
    cart also stays within ``|x| <= TRACK`` (2.4 m) throughout the run. ``given``: controllers of
    the caller's own, found by name before the library's.
    """
    x0 = pole_starts(torch.linspace(-math.pi, math.pi, thetas + 1)[1:], torch.linspace(-2.0, 2.0, omegas))
    variants = {"nominal": {}, "m-20%": {"m": 0.08}, "m+20%": {"m": 0.12}, "l-20%": {"l": 0.4}, "l+20%": {"l": 0.6}}
    problem = HeldUp([load_controller(name, wrap_angle, given) for name in names],
                     [CartPole(**change) for change in variants.values()], t_end)
    n, v, s = len(names), len(variants), x0.shape[0]
    index = torch.cartesian_prod(torch.arange(n), torch.arange(v), torch.arange(s))
    rows = torch.cat([index[:, :2].to(x0.dtype), x0[index[:, 2]]], dim=1)
    with workers_for(problem) as held_up:
        score = held_up.evaluate(rows).fitness.reshape(n, v, s)
    out, on_track, counts = {}, {}, {}
    for i, name in enumerate(names):
        rates, held = {}, {}
        count = torch.zeros(2, s, dtype=torch.int64)
        for j, label in enumerate(variants):
            up, kept = score[i, j] >= 1, score[i, j] >= 2
            rates[label] = float(up.float().mean())
            held[label] = float(kept.float().mean())
            count += torch.stack([up, kept]).long()
        rates["overall"] = sum(rates.values()) / len(variants)
        held["overall"] = sum(held.values()) / len(variants)
        out[name], on_track[name], counts[name] = rates, held, count.reshape(2, thetas, omegas)
    if figure is not None:
        from . import figures

        figures.robustness_map(counts, x0[:, 1].reshape(thetas, omegas)[:, 0], x0[:, 3].reshape(thetas, omegas)[0],
                               len(variants), figure, TRACK)
    return {"starts": x0.shape[0], "criterion": "|theta| < 0.1 rad over the final 2 s",
            "angle": "wrapped" if wrap_angle else "as the controller reads it", "success": out,
            "track": TRACK, "success_on_track": on_track}
