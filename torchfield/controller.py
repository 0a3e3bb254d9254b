"""Layered neural-field controllers: Input -> Representation -> Action (thesis section 4.4)."""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import torch
from torch import nn

from .coding import VectorCoder
from .connection import Connection
from .field import NeuralField
from .integrators import Integrator
from .validation import check_dt


class ControllerStep(NamedTuple):
    """What one controller step produces; ``input`` and ``rates`` are kept for plots."""

    action: torch.Tensor  # (B,) or (B, K)
    state: torch.Tensor | None  # representation potential u, (B, *shape); None for the direct variant
    input: torch.Tensor  # the coded input layer, (B, *shape)
    rates: torch.Tensor  # what the action is decoded from, (B, *shape)


@runtime_checkable
class Controller(Protocol):
    """What a closed loop asks of a controller: a start state for a batch, then one pure step
    per control period.

    ``initial_state(batch_size)`` is the state of ``batch_size`` controllers at rest (None for
    a controller without one). ``act(state, observation)`` takes that state and the
    observations ``(B, obs)`` and returns a :class:`ControllerStep`: the actions ``(B,)`` or
    ``(B, K)`` and the next state, leaving the module as it was, so that ``torch.func`` can map
    it over parameter sets and differentiate it. :class:`LayeredController` is one; so is any
    module with the two methods (``isinstance(m, Controller)`` checks that they exist).
    """

    def initial_state(self, batch_size: int) -> Any: ...

    def act(self, state: Any, observation: torch.Tensor) -> ControllerStep: ...


class LayeredController(nn.Module):
    r"""A strictly layered field controller.

    * **Input**: a static layer, ``u_1 = coder(observation)`` (no dynamics).
    * **Representation**: a :class:`~torchfield.NeuralField`, driven by
      ``s = input_connection(u_1)`` and integrated for ``dt`` per control step.
    * **Action**: ``decoder(action_connection(f(u_2)))``, the firing of the representation
      optionally filtered by an action kernel, read out as a value.

    The *direct* variant (:meth:`direct`) has no representation: the action is decoded
    from the input layer, optionally filtered.

    Args:
        coder: a :class:`~torchfield.coding.VectorCoder` for the observation.
        representation: the processing field, or ``None`` for the direct variant.
        decoder: any readout module, ``(B, *shape) -> action``.
        input_connection: kernel from input to representation (required with a representation).
        action_connection: optional output filter kernel.
        dt: control period, one field step per call.
        method: integrator for the representation field.

    Two ways to run it: functionally, ``act(state, observation)`` returns a
    :class:`ControllerStep` and leaves the module untouched (for ``torch.func`` and
    BPTT); or statefully, ``reset(batch_size)`` then ``controller(observation)``.
    """

    def __init__(
        self,
        coder: VectorCoder,
        representation: NeuralField | None,
        decoder: nn.Module,
        *,
        input_connection: Connection | None = None,
        action_connection: Connection | None = None,
        dt: float = 0.025,
        method: str | Integrator = "rk4",
    ) -> None:
        super().__init__()
        if representation is not None:
            if input_connection is None:
                raise ValueError("a representation field needs an `input_connection` from the input layer")
            if input_connection.shape != representation.shape:
                raise ValueError(
                    f"`input_connection` grid {input_connection.shape} differs from the field's {representation.shape}"
                )
        if tuple(coder.shape) != tuple((representation or coder).shape):
            raise ValueError(f"the coder's grid {coder.shape} must match the field's {representation.shape}")
        self.coder = coder
        self.representation = representation
        self.decoder = decoder
        self.input_connection = input_connection
        self.action_connection = action_connection
        self.dt = float(check_dt(dt))
        self.method = method
        # the held state of the stateful API: a buffer, so `.to()` moves it, but not saved
        self.register_buffer("state", None, persistent=False)

    @classmethod
    def direct(
        cls, coder: VectorCoder, decoder: nn.Module, *, action_connection: Connection | None = None
    ) -> LayeredController:
        """The thesis's input-field architecture: decode the action from the input layer."""
        return cls(coder, None, decoder, action_connection=action_connection)

    def initial_state(self, batch_size: int) -> torch.Tensor | None:
        if self.representation is None:
            return None
        return self.representation.initial_state(batch_size)

    def act(self, state: torch.Tensor | None, observation: torch.Tensor) -> ControllerStep:
        """One control step from ``state`` (pure: the module is not modified)."""
        code = self.coder(observation)
        if self.representation is None:
            rates, new_state = code, None
        else:
            stimulus = self.input_connection(code)
            new_state = self.representation.step(state, stimulus, dt=self.dt, method=self.method)
            rates = self.representation.activation(new_state)
        out = rates if self.action_connection is None else self.action_connection(rates)
        return ControllerStep(self.decoder(out), new_state, code, rates)

    def reset(self, batch_size: int) -> None:
        """Start ``batch_size`` controllers from rest."""
        self.state = self.initial_state(batch_size)
        self._batch = batch_size

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Stateful step: the action for ``observation``, advancing the held state."""
        if not hasattr(self, "_batch"):
            raise ValueError("no controller state yet: call `controller.reset(batch_size)` before the first step")
        if observation.shape[0] != self._batch:
            raise ValueError(f"`observation` has batch {observation.shape[0]} but reset() was for {self._batch}")
        step = self.act(self.state, observation)
        self.state = step.state
        return step.action
