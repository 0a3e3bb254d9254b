"""The interface every plant shares: batched state, a derivative, an optional event and jump, and
steps on the hybrid simulator with any of torchfield's integrators."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from torchfield.integrators import Derivative, Integrator, get_integrator
from torchfield.validation import check_dt, check_finite, check_tensor

from .events import Event
from .hybrid import HybridSystem
from .hybrid import step as hybrid_step


class Plant(nn.Module):
    """A batched ODE plant ``d state / dt = f(state, action)``.

    Subclasses set ``state_names`` and implement :meth:`derivative`; physical constants are
    buffers (or parameters, where gradients should reach them), so ``.to(device, dtype)``
    moves them. Options such as wrapping act in :meth:`post_step`, never inside the physics.
    A plant with a state event (a heel strike) sets ``event`` and implements :meth:`jump`;
    :meth:`step` then locates and applies it per sample.

    Args:
        method: the integrator of :meth:`step` and of the plant's simulations: ``"euler"``,
            ``"midpoint"``, ``"rk4"``, ``"dopri5"`` or an :class:`~torchfield.integrators.Integrator`.

    Shape: ``state`` ``(B, len(state_names))``; ``action`` ``(B,)`` or ``(B, action_dim)``.
    """

    state_names: tuple[str, ...] = ()
    event: Event | None = None

    def __init__(self, *, method: str | Integrator = "rk4") -> None:
        super().__init__()
        self.integrator = get_integrator(method)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    def _reference(self) -> torch.Tensor:
        return next(iter(self.buffers()))

    def check_state(self, state: torch.Tensor, name: str = "state") -> torch.Tensor:
        check_tensor(state, name, self._reference())
        if state.ndim != 2 or state.shape[1] != self.state_dim:
            raise ValueError(
                f"`{name}` must have shape (B, {self.state_dim}) for ({', '.join(self.state_names)}), "
                f"got {tuple(state.shape)}"
            )
        check_finite(state, name)
        return state

    def initial_state(self, batch_size: int = 1, **values: float | torch.Tensor) -> torch.Tensor:
        """A ``(batch_size, state_dim)`` state, zero except for the named components,
        e.g. ``initial_state(3, theta=torch.tensor([0.1, 0.2, 0.3]))``."""
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"`batch_size` must be a positive int, got {batch_size!r}")
        ref = self._reference()
        state = torch.zeros(batch_size, self.state_dim, dtype=ref.dtype, device=ref.device)
        for name, value in values.items():
            if name not in self.state_names:
                raise ValueError(f"unknown state variable {name!r}; expected one of {self.state_names}")
            state[:, self.state_names.index(name)] = torch.as_tensor(value, dtype=ref.dtype, device=ref.device)
        return state

    def derivative(self, state: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def jump(self, state: torch.Tensor) -> torch.Tensor:
        """The state right after :attr:`event` (plants with an event implement it)."""
        raise NotImplementedError(f"{type(self).__name__} has no jump map")

    def with_input(self, action: torch.Tensor | None, batch: int) -> Callable[[torch.Tensor], torch.Tensor]:
        """``state -> derivative`` under ``action`` held over a step. Subclasses may check and
        prepare the action (and constant coefficients) once here instead of at every stage."""
        return lambda y: self.derivative(y, action)

    def post_step(self, state: torch.Tensor) -> torch.Tensor:
        """Applied after every step (e.g. position wrapping). Identity by default."""
        return state

    def step(
        self,
        state: torch.Tensor,
        action: torch.Tensor | None = None,
        *,
        dt: float,
        method: str | Integrator | None = None,
    ) -> torch.Tensor:
        """One step of length ``dt`` with the action held constant (zero-order hold), with the
        plant's event located and applied per sample inside it (at most one per sample).

        ``method`` overrides the plant's integrator for this step.
        """
        integrator = self.integrator if method is None else get_integrator(method)
        self.check_state(state)
        check_dt(dt, dtype=state.dtype)
        if self.event is not None and action is not None:
            # one action per sample, so that the samples that fire the event take their own
            action = torch.as_tensor(action, dtype=state.dtype, device=state.device)
            if action.ndim == 0:
                action = action.expand(state.shape[0])
        return self.post_step(hybrid_step(ZeroOrderHold(self, state.shape[0]), state, action, dt, integrator).y)


class ZeroOrderHold(HybridSystem):
    """A plant under an action held over the step, as a hybrid system: ``q`` is the action.

    The plant's :meth:`Plant.with_input` prepares the action once per flow (per step, and once more
    for the samples that fire the event, with their rows of the action). ``batch`` (default: the
    action's rows) is what a whole-batch action is checked against."""

    def __init__(self, plant: Plant, batch: int | None = None) -> None:
        self.plant, self.event, self.batch = plant, plant.event, batch

    def flow(self, action: torch.Tensor | None) -> Derivative:
        # with an event the action is one row per sample (see Plant.step), and the samples that
        # fire it come with their rows; without one the action is checked against the whole batch
        rows = isinstance(action, torch.Tensor) and action.ndim >= 1
        subset = self.event is not None and rows
        batch = action.shape[0] if subset or (self.batch is None and rows) else (self.batch or 1)
        rates = self.plant.with_input(action, batch)
        return lambda t, y: rates(y)

    def jump(self, y: torch.Tensor, action: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        return self.plant.jump(y), action
