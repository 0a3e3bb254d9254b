"""The interface every plant shares: batched state, a derivative, and steps through torchfield's integrators."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from torchfield.integrators import Integrator, get_integrator
from torchfield.validation import check_dt, check_finite, check_tensor


class Plant(nn.Module):
    """A batched ODE plant ``d state / dt = f(state, action)``.

    Subclasses set ``state_names`` and implement :meth:`derivative`; physical constants are
    buffers (or parameters, where gradients should reach them), so ``.to(device, dtype)``
    moves them. Options such as wrapping act in :meth:`post_step`, never inside the physics.

    Shape: ``state`` ``(B, len(state_names))``; ``action`` ``(B,)`` or ``(B, action_dim)``.
    """

    state_names: tuple[str, ...] = ()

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

    def held(self, action: torch.Tensor | None, batch: int) -> Callable[[torch.Tensor], torch.Tensor]:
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
        method: str | Integrator = "rk4",
    ) -> torch.Tensor:
        """One step of length ``dt`` with the action held constant (zero-order hold)."""
        check_dt(dt)
        integrator = get_integrator(method)
        self.check_state(state)
        rates = self.held(action, state.shape[0])
        return self.post_step(integrator.step(lambda t, y: rates(y), 0.0, state, dt))
