"""P parameter sets of one controller, acting side by side as one controller of P x E rows."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.utils._pytree import tree_map

from torchfield.controller import ControllerStep


class _Calls(nn.Module):
    """``controller``'s ``initial_state`` / ``act`` (or ``forward``) as this module's ``forward``,
    so that ``functional_call`` can swap its parameters for any of them."""

    def __init__(self, controller: nn.Module) -> None:
        super().__init__()
        self.controller = controller

    def forward(self, state: Any, observation: torch.Tensor | None, batch: int = 0) -> Any:
        ctl = self.controller
        if observation is None:
            return ctl.initial_state(batch)
        if not (hasattr(ctl, "act") and hasattr(ctl, "initial_state")):
            return None, ctl(observation)
        step = ctl.act(state, observation)
        return step.state, step.action


class PopulationController(nn.Module):
    r"""P parameter sets of ``controller``, acting on a batch of ``P E`` rows as one
    :class:`torchfield.Controller`.

    Row ``b`` belongs to individual ``b // E`` (individual-major), and each individual's E rows
    are one batch of its own controller:

    .. math:: a_{iE + e} = \mathrm{act}_{\theta_i}(s_{iE + e}, o_{iE + e}).

    ``initial_state(P E)`` and ``act(state, observation)`` map the controller over the
    parameter sets with ``torch.func.vmap`` of ``functional_call`` (noise, if any, drawn once
    for all of them); the state (a tensor, or a tuple or dict of them) is kept flat, ``(P E, ...)``,
    as any controller's is. The
    parameter sets are buffers (``p0``, ``p1``, ... for :attr:`names`), so a compiled program
    that reads this module takes them as inputs and serves every population of one size.

    Args:
        controller: the module (a :class:`torchfield.Controller`, or a stateless ``forward``).
        params: ``{name: (P, *shape)}``, names as in ``controller.named_parameters()``; the
            parameters it does not name keep the module's values.
    """

    def __init__(self, controller: nn.Module, params: dict[str, torch.Tensor]) -> None:
        super().__init__()
        self.calls = _Calls(controller)
        self.names: tuple[str, ...] = ()
        self.params = params

    @property
    def controller(self) -> nn.Module:
        return self.calls.controller

    @property
    def params(self) -> dict[str, torch.Tensor]:
        """The parameter sets, ``name -> (P, ...)``."""
        return {name: getattr(self, f"p{i}") for i, name in enumerate(self.names)}

    @params.setter
    def params(self, values: dict[str, torch.Tensor]) -> None:
        if not values:
            raise ValueError("`params` must name at least one parameter, as {name: (P, *shape)}")
        for i in range(len(self.names)):
            delattr(self, f"p{i}")
        self.names = tuple(values)
        for i, value in enumerate(values.values()):
            self.register_buffer(f"p{i}", value)

    @property
    def size(self) -> int:
        """P, the number of parameter sets."""
        return self.p0.shape[0]

    def _prefixed(self) -> dict[str, torch.Tensor]:
        return {f"controller.{name}": value for name, value in self.params.items()}

    def _rows(self, batch: int) -> int:
        if batch % self.size:
            raise ValueError(f"`batch` must be a multiple of the population size {self.size}, got {batch}")
        return batch // self.size

    def initial_state(self, batch_size: int) -> Any:
        rows = self._rows(batch_size)
        ctl = self.controller
        if not hasattr(ctl, "initial_state") or ctl.initial_state(rows) is None:  # stateless stays stateless
            return None

        def one(p: dict[str, torch.Tensor]) -> Any:
            return torch.func.functional_call(self.calls, p, (None, None, rows))

        state = torch.func.vmap(one, randomness="same")(self._prefixed())  # each from its own parameters
        return tree_map(lambda leaf: leaf.reshape(batch_size, *leaf.shape[2:]), state)

    def act(self, state: Any, observation: torch.Tensor) -> ControllerStep:
        rows = self._rows(observation.shape[0])
        obs = observation.reshape(self.size, rows, *observation.shape[1:])
        if state is None:
            def stateless(p: dict[str, torch.Tensor], o: torch.Tensor) -> torch.Tensor:
                return torch.func.functional_call(self.calls, p, (None, o))[1]

            action = torch.func.vmap(stateless, randomness="same")(self._prefixed(), obs)
        else:
            def one(p: dict[str, torch.Tensor], s: Any, o: torch.Tensor) -> tuple[Any, torch.Tensor]:
                return torch.func.functional_call(self.calls, p, (s, o))

            state = tree_map(lambda leaf: leaf.reshape(self.size, rows, *leaf.shape[1:]), state)
            state, action = torch.func.vmap(one, randomness="same")(self._prefixed(), state, obs)
            state = tree_map(lambda leaf: leaf.reshape(observation.shape[0], *leaf.shape[2:]), state)
        action = action.reshape(observation.shape[0], *action.shape[2:])
        return ControllerStep(action, state, observation, observation)
