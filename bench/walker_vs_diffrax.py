"""Walker strides against diffrax: ``jit(vmap(diffeqsolve))`` with an ``Event`` and Newton root-finding.

The same Poincare map as :mod:`bench.walker_strides` (Garcia's passive walker, gamma 0.009,
float64). Before any timing, diffrax at a tight tolerance (Tsit5, rtol 1e-12) must reproduce
the fixed point of the tight scipy reference and the next Poincare points of a set of states
to ``AGREE`` (1e-9). Then every configuration's fixed-point error ``|P(v*) - v*|_inf`` is
measured; at batch 1024 and 8192, torchfield's fastest configuration with an error of at most
``ERROR`` (1e-7) is timed against the fastest diffrax solver with at most the same error.
Target: 2x. Needs the ``bench`` extra (jax, diffrax).
"""

from __future__ import annotations

import math
import os

import numpy as np
import torch

from plants.accuracy import DEFAULT_TOL, choose
from torchfield import no_validation

from .timing import medians, threads
from .walker_strides import GAMMA, GARCIA_V_STAR, continuous_fixed_point, make_walker, scipy_stride, walker_states

NAME = "walker strides vs diffrax"
AGREE, ERROR, TARGET = 1e-9, 1e-7, 2.0
DEFAULT_PEER = "Tsit5 dt=0.2"
OURS = ((None, None), ("rk4", 0.2), ("rk4", 0.1), ("rk4", 0.05), ("dopri5", 0.2), ("dopri5", 0.1),
        ("dop853", 0.8), ("dop853", 0.4))  # (None, None): the default SimplestWalker's stride(v)
# (label, solver name, fixed step or None, rtol or None)
PEERS = [("Tsit5 dt=0.2", "Tsit5", 0.2, None), ("Tsit5 dt=0.1", "Tsit5", 0.1, None),
         ("Dopri8 dt=0.4", "Dopri8", 0.4, None), ("Dopri8 dt=0.2", "Dopri8", 0.2, None),
         ("Tsit5 rtol=1e-6", "Tsit5", None, 1e-6), ("Tsit5 rtol=1e-8", "Tsit5", None, 1e-8),
         ("Dopri8 rtol=1e-8", "Dopri8", None, 1e-8)]


def diffrax_strides(solver: str, dt: float | None, rtol: float | None):
    """A jitted, vmapped stride map ``(B, 2) -> (B, 2)`` by diffrax (NaN where no strike in 10 s)."""
    import diffrax
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    jax.config.update("jax_enable_x64", True)

    def rhs(t, y, args):
        theta, phi, theta_dot, phi_dot = y
        s = jnp.sin(theta - GAMMA)
        return jnp.stack([theta_dot, phi_dot, s, s + jnp.sin(phi) * (theta_dot * theta_dot - jnp.cos(theta - GAMMA))])

    def strike(t, y, args, **kwargs):
        # g = phi - 2 theta, guarded as in bench.walker_strides: -1 until theta < 0 and g rises
        g, g_dot = y[1] - 2.0 * y[0], y[3] - 2.0 * y[2]
        return jnp.where((y[0] < 0.0) & (g_dot > 0.0), g, -1.0)

    method = getattr(diffrax, solver)()
    controller = (diffrax.ConstantStepSize() if rtol is None
                  else diffrax.PIDController(rtol=rtol, atol=rtol * 1e-2))
    event = diffrax.Event(strike, root_finder=optx.Newton(rtol=1e-12, atol=1e-14))

    def one(v):
        theta, theta_dot = v[0], v[1]
        y0 = jnp.stack([theta, 2 * theta, theta_dot, (1 - jnp.cos(2 * theta)) * theta_dot])
        sol = diffrax.diffeqsolve(diffrax.ODETerm(rhs), method, 0.0, 10.0, dt if dt is not None else 0.05, y0,
                                  stepsize_controller=controller, event=event, max_steps=4096, throw=False)
        y = sol.ys[-1]
        hit = sol.result == diffrax.RESULTS.event_occurred
        out = jnp.stack([-y[0], jnp.cos(2 * y[0]) * y[2]])
        return jnp.where(hit, out, jnp.nan)

    fn = jax.jit(jax.vmap(one))
    return lambda v: np.asarray(fn(v).block_until_ready())


def run(quick: bool = False) -> dict:
    # one thread each: XLA's spinning pool and torch's OpenMP threads on the same two cores slow
    # each other down by up to 5x when timed in turn (set before jax starts)
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    try:
        import diffrax  # noqa: F401
    except ImportError as err:
        return {"name": NAME, "skipped": f"diffrax is not installed ({err}); pip install -e '.[bench]'"}
    torch.set_default_dtype(torch.float64)
    v_star, residual = continuous_fixed_point(GARCIA_V_STAR)
    batches = (256,) if quick else (1024, 8192)
    states = walker_states(max(batches)).numpy()
    check_states = states[:8]
    ref_next = np.stack([scipy_stride(x) for x in check_states])
    tight = diffrax_strides("Tsit5", None, 1e-12)
    tight_fp = float(np.abs(tight(v_star[None])[0] - v_star).max())
    tight_next = float(np.abs(tight(check_states) - ref_next).max())
    check = {"reference_fixed_point": v_star.tolist(), "reference_residual": residual,
             "diffrax_fixed_point_error": tight_fp, "diffrax_next_points_diff": tight_next,
             "passed": tight_fp <= AGREE and tight_next <= AGREE}
    def ours(method: str | None, dt: float | None):
        walker = make_walker(method)

        def strides(v: torch.Tensor):
            with torch.no_grad(), no_validation():
                return walker.stride(v, dt=dt)
        return strides

    configs = []
    for method, dt in OURS:
        if dt is not None:
            label = f"{method} dt={dt:g}"
        else:  # the default stride(): method and step chosen for DEFAULT_TOL on the batch's states
            integrator, step = choose(make_walker(method), torch.from_numpy(states[:min(batches)]), DEFAULT_TOL)
            label = f"default stride() ({integrator.name}, tol {DEFAULT_TOL:g}: dt={step:g})"
        fp = float(np.abs(ours(method, dt)(torch.from_numpy(v_star[None]))[0][0].numpy() - v_star).max())
        configs.append({"side": "torchfield", "config": label, "error": fp, "make": ours(method, dt),
                        "default": label.startswith("default")})
    for label, solver, dt, rtol in PEERS:
        fn = diffrax_strides(solver, dt, rtol)
        fp = float(np.abs(fn(v_star[None])[0] - v_star).max())
        configs.append({"side": "diffrax", "config": label, "error": fp, "make": fn})
    rows = []
    for batch in batches:
        v_np = states[:batch]
        v_t = torch.from_numpy(v_np)
        fns = [(lambda c=c, v=v_t: c["make"](v)) if c["side"] == "torchfield" else (lambda c=c, v=v_np: c["make"](v))
               for c in configs]
        with threads(1):
            times = medians(fns, repeats=3 if quick else 5, target=0.2)
        rates = [batch / t for t in times]
        for c, rate in zip(configs, rates):
            rows.append({"case": f"{c['side']} {c['config']}, batch {batch}", "strides_per_s": rate,
                         "fixed_point_error": c["error"]})
        ok = [(c, r) for c, r in zip(configs, rates) if c["error"] <= ERROR]
        ours_best = max(((c, r) for c, r in ok if c["side"] == "torchfield"), key=lambda x: x[1], default=None)
        peer_best = max(((c, r) for c, r in ok if c["side"] == "diffrax"), key=lambda x: x[1], default=None)
        default = next(((c, r) for c, r in zip(configs, rates) if c.get("default")), None)
        peer = next(((c, r) for c, r in zip(configs, rates) if c["config"] == DEFAULT_PEER), None)
        if default and peer:
            ratio = default[1] / peer[1]
            both = default[0]["error"] <= ERROR and peer[0]["error"] <= ERROR
            rows.append({"case": f"default stride() against {DEFAULT_PEER}, batch {batch}",
                         "torchfield": default[0]["config"], "diffrax": DEFAULT_PEER, "speedup": ratio,
                         "target": f">= {TARGET:g}x", "met": both and ratio >= TARGET and check["passed"]})
        if ours_best and peer_best:
            ratio = ours_best[1] / peer_best[1]
            rows.append({"case": f"matched at error <= {ERROR:g}, batch {batch}",
                         "torchfield": ours_best[0]["config"], "diffrax": peer_best[0]["config"],
                         "speedup": ratio, "target": f">= {TARGET:g}x", "met": ratio >= TARGET and check["passed"]})
    notes = [f"fixed point v* = ({v_star[0]:.10f}, {v_star[1]:.10f}) by Newton on scipy DOP853 at rtol 1e-12",
             "diffrax: jit(vmap(diffeqsolve)) with Event + optimistix Newton; timed after its compile",
             "one thread each (torch.set_num_threads(1); XLA without its Eigen pool); jax on CPU with x64"]
    if not math.isfinite(tight_fp):
        notes.append("diffrax found no strike from v*")
    return {"name": NAME, "check": check, "rows": rows, "notes": notes}
