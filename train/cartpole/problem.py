"""The cart-pole as a training problem: fitness F1 of a controller's rollouts from a set of starts.

Every cart-pole trainer (``python -m train``, ``python -m train.cartpole evolve`` and
``bptt``) builds its :class:`~train.problems.problem.RolloutProblem` with :func:`cartpole_problem`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import nn

from plants import CartPole
from plants.cartpole import DT, TRACK
from torchfield.validation import check_positive

from ..problems.fitness import stability_f1
from ..problems.params import ParameterSpace
from ..problems.problem import ProblemSum, RolloutProblem
from ..problems.rollout import ClosedLoop

Fitness = Callable[[torch.Tensor, torch.Tensor, float], torch.Tensor]
FIELD_KERNELS = ("input_connection.kernel.values", "representation.kernel.values")  # input and recurrence arrays
# the thesis's evolution starts: pi/6, pi/3 and the worst case, hanging down (pi); two more for robustness
EVOLVE_STATES = [(0.0, math.pi / 6, 0.0, 0.0), (0.0, math.pi / 3, 0.0, 0.0), (0.0, math.pi, 0.0, 0.0),
                 (0.0, -math.pi / 4, 0.0, 1.0), (0.0, -2.0, 0.0, -1.0)]


def f1(states: torch.Tensor, actions: torch.Tensor, dt: float) -> torch.Tensor:
    """F1 (:func:`train.problems.fitness.stability_f1`) of each rollout; the forces do not count."""
    return stability_f1(states, dt)


def f1_to_goal(x_goal: float, weight: float = 1.0) -> Fitness:
    r"""F1 with ``weight`` times the cart's distance to ``x_goal`` in place of ``|x|`` (the
    positioning task): the cost under the integral is ``theta^4 + w |x - x_goal| / 10``.

    With ``w = 1`` (the thesis's F1) 2 m of error held for the whole run costs 0.2 points,
    against about 97 for a pole that falls; a larger ``w`` makes the distance worth learning.

    Args:
        x_goal: the goal position (m).
        weight: ``w``, positive.
    """
    weight = float(check_positive(weight, "weight"))

    def fitness(states: torch.Tensor, actions: torch.Tensor, dt: float) -> torch.Tensor:
        shifted = states.clone()
        shifted[..., 0] = weight * (states[..., 0] - x_goal)
        return stability_f1(shifted, dt)

    return fitness


def upright_on_track(limit: float = TRACK, sharpness: float = 8.0, bonus: float = 0.0) -> Fitness:
    r"""How long the pole is up while the cart is still on the track, as a share of the run (0-100).

    .. math::
        F = \frac{100}{T} \int_0^T a(t) \left[(1 - b) \left(\frac{1 + \cos\theta(t)}{2}\right)^{s}
            + b\right] dt, \qquad a(t) = [\,|x(t')| \le L \text{ for all } t' \le t\,]

    The run ends, as on Gymnasium's track, once the cart first passes ``|x| = L``: nothing after
    counts. The power ``s`` makes the pole's score near 1 only close to upright (0.5 at 0.58 rad
    for ``s = 8``), so a pole spinning round, which F1 scores at about 80, earns about 20 here.

    The bonus ``b`` pays for time on the track whatever the pole does, so that a swing-up which
    stays on the track scores above one that leaves it before the pole is up.

    Args:
        limit: the track's half-length ``L`` (m), positive (default Gymnasium's 2.4 m).
        sharpness: ``s``, positive.
        bonus: ``b`` in ``[0, 1)`` (default 0).
    """
    limit = float(check_positive(limit, "limit"))
    sharpness = float(check_positive(sharpness, "sharpness"))
    if isinstance(bonus, bool) or not isinstance(bonus, (int, float)) or not 0 <= bonus < 1:
        raise ValueError(f"`bonus` must be a number in [0, 1), got {bonus!r}")

    def fitness(states: torch.Tensor, actions: torch.Tensor, dt: float) -> torch.Tensor:
        x, theta = states[1:, :, 0], states[1:, :, 1]
        alive = torch.cumprod((x.abs() <= limit).to(states.dtype), dim=0)
        pole = ((1 + torch.cos(theta)) / 2) ** sharpness
        return 100 * (alive * ((1 - bonus) * pole + bonus)).mean(dim=0)

    return fitness


def f1_with_swing_energy(weight: float, plant: CartPole | None = None) -> Fitness:
    r"""F1 less ``weight`` times the pole's mean squared energy error: a loss whose short windows
    point uphill while the pole swings.

    .. math::
        F = F_1 - 100 \, w \, \frac{1}{T} \int_0^T e(t)^2 dt, \qquad
        e = \frac{\tfrac12 (I/m) \dot\theta^2 - g l (1 - \cos\theta)}{2 g l},

    with ``I/m = l^2`` for a point pole and ``(4/3) l^2`` for a rod, so ``e = 0`` upright at rest
    and ``-1`` hanging at rest. Over a truncated window F1 barely moves while the pole swings,
    but ``e`` rises with every useful push; once the pole is up both terms agree.

    Args:
        weight: ``w >= 0`` (``0`` is F1).
        plant: the cart-pole whose ``l``, ``g`` and pole model set ``e`` (default :class:`CartPole`).
    """
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight) or weight < 0:
        raise ValueError(f"`weight` must be a finite number >= 0, got {weight!r}")
    plant = CartPole() if plant is None else plant
    l, g = float(plant.l), float(plant.g)
    inertia = l * l * (4.0 / 3.0 if plant.pole == "rod" else 1.0)

    def fitness(states: torch.Tensor, actions: torch.Tensor, dt: float) -> torch.Tensor:
        theta, omega = states[1:, :, 1], states[1:, :, 3]
        e = (0.5 * inertia * omega**2 - g * l * (1 - torch.cos(theta))) / (2 * g * l)
        return stability_f1(states, dt) - 100 * weight * (e**2).mean(dim=0)

    return fitness


START_KINDS = ("thesis", "grid", "wide")


def pole_starts(theta0: torch.Tensor, omega0: torch.Tensor) -> torch.Tensor:
    """Every pair of ``theta0 (A,)`` and ``omega0 (W,)``, as ``(A W, 4)`` states with the cart at
    rest at 0, row-major over ``theta0``."""
    grid = torch.cartesian_prod(theta0, omega0)
    states = torch.zeros(grid.shape[0], 4, dtype=grid.dtype)
    states[:, 1], states[:, 3] = grid[:, 0], grid[:, 1]
    return states


def start_states(kind: str) -> torch.Tensor:
    """``thesis``: pi/6, pi/3, pi and two more; ``grid``: those plus 8 angles x omega0 = +-1;
    ``wide``: 16 angles half a step off ``k pi / 8`` times omega0 in ``{-1.5, 0, 1.5}`` (48), none of
    them a start of the robustness test (angles ``k pi / 6``, omega0 in ``{-2, -1, 0, 1, 2}``)."""
    if kind not in START_KINDS:
        raise ValueError(f"`kind` must be one of {', '.join(map(repr, START_KINDS))}, got {kind!r}")
    if kind == "wide":
        theta = -math.pi + (torch.arange(16) + 0.5) * (2 * math.pi / 16)
        return pole_starts(theta, torch.tensor([-1.5, 0.0, 1.5]))
    states = list(EVOLVE_STATES)
    if kind == "grid":
        for theta in torch.linspace(-math.pi, math.pi, 9)[1:].tolist():
            states += [(0.0, theta, 0.0, -1.0), (0.0, theta, 0.0, 1.0)]
    return torch.tensor(states)


PLANT_KINDS = ("nominal", "randomised")
SPREAD = 0.25  # randomised plants: pole mass and length each within +-25% of the thesis's


def training_plants(kind: str, count: int = 4, seed: int = 0) -> list[CartPole]:
    """The plants a controller is trained on: ``nominal`` is the thesis's alone; ``randomised``
    adds ``count`` plants whose pole mass ``m`` and length ``l`` are drawn, independently and
    uniformly, within +-:data:`SPREAD` of the thesis's (seeded by ``seed``).

    Both parameters move at once, so a drawn plant is almost surely none of the robustness
    test's variants, each of which changes one parameter by exactly 20%.
    """
    if kind not in PLANT_KINDS:
        raise ValueError(f"`kind` must be one of {', '.join(map(repr, PLANT_KINDS))}, got {kind!r}")
    plants = [CartPole()]
    if kind == "randomised":
        g = torch.Generator().manual_seed(seed)
        scale = 1 + SPREAD * (2 * torch.rand(count, 2, generator=g, dtype=torch.float64) - 1)
        plants += [CartPole(m=0.1 * float(a), l=0.5 * float(b)) for a, b in scale]
    return plants


def cartpole_problem(controller: nn.Module, initial_states: torch.Tensor, *, t_end: float, dt: float = DT,
                     tuned: Sequence[str] = FIELD_KERNELS, fitness: Fitness = f1,
                     truncate: int | None = None, compiled: bool = False,
                     plants: Sequence[CartPole] | None = None, log: Sequence[str] = ()) -> RolloutProblem | ProblemSum:
    """Tune the parameters ``tuned`` of ``controller`` on the thesis's cart-pole for ``fitness``.

    Args:
        controller: the module to tune (``initial_state`` / ``act``).
        initial_states: ``(K, 4)`` starts ``(x, theta, x_dot, theta_dot)``.
        t_end, dt: rollout length and step (s).
        tuned: parameter names, as in ``controller.named_parameters()``.
        fitness: ``(states, actions, dt) -> (N,)``, higher is better (default F1).
        truncate: truncated-BPTT window in steps (``None``: the whole rollout).
        compiled: evaluate populations as one stack of rollouts in compiled chunks
            (see :class:`~train.problems.rollout.ClosedLoop`).
        plants: the plants every start runs on (default the thesis's alone); with several, the
            fitness is the mean over them (:func:`training_plants`).
        log: the tuned parameters searched as ``log |value|`` (positive gains).
    """
    space = ParameterSpace(controller, list(tuned), log=log)
    plants = [CartPole()] if plants is None else list(plants)
    if not plants:
        raise ValueError("`plants` must hold at least one CartPole (or be None for the thesis's)")
    if len(plants) == 1:
        loop = ClosedLoop(controller, plants[0], t_end=t_end, dt=dt, truncate=truncate, compiled=compiled)
        return RolloutProblem(loop, initial_states, fitness, space=space)
    n = len(plants)

    def share(states: torch.Tensor, actions: torch.Tensor, dt: float) -> torch.Tensor:
        return fitness(states, actions, dt) / n

    return ProblemSum(*(RolloutProblem(ClosedLoop(controller, p, t_end=t_end, dt=dt, truncate=truncate,
                                                  compiled=compiled), initial_states, share, space=space)
                        for p in plants))
