r"""Grid steps chosen by accuracy: the largest step whose stride error is within a tolerance.

The walker's stride map ``P_h`` (one heel strike to the next, on the grid step ``h`` of the
walker's integrator, the event located on that integrator's own step map) converges to the
exact map ``P`` as ``h -> 0``, as ``h**p`` for a smooth flow. Halving the step gives the
classical estimate of the error of the coarser map,

.. math::
    \|P_h(v) - P(v)\|_\infty \approx \|P_h(v) - P_{h/2}(v)\|_\infty \,/\, (1 - 2^{-p}),

which overstates it by at most 7% for ``p >= 4`` and is exact in the limit. :func:`choose_step`
walks down the ladder ``h = 0.4, 0.2, 0.1, ...`` on a few of the caller's states and takes the
first ``h`` whose estimate is within ``tol`` and shrinks on the next halving (so that two maps
agreeing by chance are not taken for converged ones). A walker built without a ``method``
also has its integrator chosen (:func:`choose`): the one of RK4, Dormand-Prince 5 and DOP853
that meets ``tol`` with the fewest evaluations of the flow per second walked. On the passive
walker at the default 1e-8 that is DOP853 at the coarsest step (its stride error there is
about 5e-11, against RK4's 3e-8 at 0.1 s). The choice is kept per walker, tolerance and
parameter values, so a batch of strides pays for it once.

A hip law whose flow jumps inside a step (a Heaviside field: cells cross threshold between grid
points) converges only as ``h**2`` or slower; where no step down to :data:`FINEST` meets
``tol``, :func:`choose_step` says so rather than run for hours.
"""

from __future__ import annotations

import hashlib
import math
import weakref
from typing import TYPE_CHECKING

import torch

from torchfield.integrators import Integrator, get_integrator
from torchfield.validation import check_positive, no_validation

from . import compiled

if TYPE_CHECKING:
    from .walker import SimplestWalker

CANDIDATES = ("rk4", "dopri5", "dop853")  # what a tolerance chooses among where the walker was given no method
DEFAULT_TOL = 1e-8  # the stride map's error when neither a step nor a tolerance is given
COARSEST = 0.4  # the ladder's first step (s); a stride of Garcia's gait lasts about 3.9 s
HALVINGS = 7  # down to FINEST = 0.4 / 2**7 = 0.003125 s
FINEST = COARSEST / 2**HALVINGS
PROBES = 4  # states of the caller's batch the estimate is made on
KEPT = 64  # choices kept per walker (one per tolerance and parameter values)
_CHOSEN: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def resolve_step(walker: SimplestWalker, v: torch.Tensor, hip_state: torch.Tensor | None, dt: float | None,
                 tol: float | None) -> tuple[float, Integrator]:
    """The grid step and integrator of a stride: ``dt`` as given on the walker's integrator, else
    what :func:`choose` picks for ``tol`` (:data:`DEFAULT_TOL` when neither is given)."""
    if dt is not None and tol is not None:
        raise ValueError("give the grid step `dt` or the error bound `tol`, not both")
    if dt is not None:
        return dt, walker.integrator
    integrator, step = choose(walker, v, DEFAULT_TOL if tol is None else tol, hip_state)
    return step, integrator


def candidates(walker: SimplestWalker) -> tuple[Integrator, ...]:
    """The integrators a tolerance chooses among: the walker's own where it was given one, else
    :data:`CANDIDATES`."""
    if walker.method is not None:
        return (walker.integrator,)
    return tuple(get_integrator(name) for name in CANDIDATES)


def choose(walker: SimplestWalker, v: torch.Tensor, tol: float, hip_state: torch.Tensor | None = None
           ) -> tuple[Integrator, float]:
    """The integrator and step of least cost, ``stages / step`` (evaluations of the flow per
    second walked), whose stride error is within ``tol`` (:func:`choose_step` for each of
    :func:`candidates`; one whose cost at the coarsest step cannot beat the best so far is
    skipped). Kept per walker, tolerance and parameter values.

    Raises:
        ValueError: no candidate meets ``tol``; the message gives the best estimate.
    """
    tol = float(check_positive(tol, "tol"))
    options = sorted(candidates(walker), key=lambda m: m.stages)
    key = ("choose", tol, _fingerprint(walker), walker.max_step_time, tuple(repr(m) + m.name for m in options))
    chosen = _CHOSEN.setdefault(walker, {})
    if key in chosen:
        return chosen[key]
    best: tuple[Integrator, float] | None = None
    failure: ValueError | None = None
    for integrator in options:
        if best is not None and integrator.stages / COARSEST >= best[0].stages / best[1]:
            continue
        try:
            step = choose_step(walker, v, tol, hip_state, integrator=integrator)
        except ValueError as err:
            failure = err
            continue
        if best is None or integrator.stages / step < best[0].stages / best[1]:
            best = integrator, step
    if best is None:
        raise failure if failure is not None else ValueError("no integrator to choose from")
    chosen[key] = best
    return best


def _fingerprint(walker: SimplestWalker) -> str:
    """What the error depends on besides the states: the structure and every parameter's value."""
    digest = hashlib.sha256(compiled.structure(walker).encode())
    for t in (*walker.parameters(), *walker.buffers()):
        digest.update(t.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


def _probe(v: torch.Tensor, hip_state: torch.Tensor | None):
    """Up to :data:`PROBES` rows with finite states (all of ``v`` if none is finite)."""
    finite = torch.isfinite(v).all(dim=1)
    if hip_state is not None:
        finite = finite & torch.isfinite(hip_state).all(dim=1)
    rows = finite.nonzero().flatten()[:PROBES]
    if rows.numel() == 0:
        rows = torch.arange(min(PROBES, v.shape[0]), device=v.device)
    return v[rows].detach(), None if hip_state is None else hip_state[rows].detach()


def choose_step(walker: SimplestWalker, v: torch.Tensor, tol: float,
                hip_state: torch.Tensor | None = None, *, integrator: Integrator | None = None) -> float:
    """The largest step of the ladder ``0.4 / 2**k`` whose stride error on ``integrator`` (default
    the walker's), estimated by halving on a few of the states ``v`` ``(B, 2)``, is within
    ``tol`` (see the module docstring).

    Samples that fall on every step of the ladder estimate nothing; if no probe state strikes at
    all, the walk is a fall whatever the step, and the finest step is returned.

    Raises:
        ValueError: no step down to :data:`FINEST` meets ``tol``; the message gives the best estimate.
    """
    tol = float(check_positive(tol, "tol"))
    integrator = walker.integrator if integrator is None else integrator
    key = (tol, _fingerprint(walker), walker.max_step_time, repr(integrator), integrator.name)
    chosen = _CHOSEN.setdefault(walker, {})
    if key in chosen:
        return chosen[key]
    while len(chosen) >= KEPT:  # an evolution's many parameter sets: the oldest choices go
        del chosen[next(iter(chosen))]
    v = walker.check_v(v)
    if hip_state is not None and (hip_state.ndim != 2 or hip_state.shape[0] != v.shape[0]):
        raise ValueError(f"`hip_state` must have shape ({v.shape[0]}, S), one row per point of `v`, "
                         f"got {tuple(hip_state.shape)}")
    from .walker import return_map  # the walker's module imports this one

    probe_v, probe_z = _probe(v, hip_state)
    with torch.no_grad(), no_validation():
        maps = [return_map(walker, probe_v, probe_z, dt=COARSEST, integrator=integrator)[0]]
        estimates: list[float] = []
        for k in range(1, HALVINGS + 3):
            maps.append(return_map(walker, probe_v, probe_z, dt=COARSEST / 2**k, integrator=integrator)[0])
            a, b = maps[-2], maps[-1]
            both = torch.isfinite(a).all(dim=1) & torch.isfinite(b).all(dim=1)
            estimates.append(float((a[both] - b[both]).abs().max()) if bool(both.any()) else math.nan)
            if len(estimates) >= 2:
                coarse, finer = estimates[-2], estimates[-1]
                if coarse * 1.1 <= tol and finer <= coarse:  # within tol, and converging
                    step = COARSEST / 2 ** (k - 2)
                    chosen[key] = step
                    return step
    if all(math.isnan(e) for e in estimates):
        chosen[key] = FINEST
        return FINEST
    best = min((e for e in estimates if not math.isnan(e)), default=math.nan)
    raise ValueError(
        f"no grid step down to {FINEST:g} s brings the stride error within `tol`={tol:g} (the smallest "
        f"estimate was {best:.2g}; a hip law whose flow jumps converges slowly): pass a larger `tol`, "
        f"or a step `dt=` and accept its error")
