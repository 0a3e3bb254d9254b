"""The branch-free, chunked simulator against the reference simulator and analytic answers: the
bouncing ball, Garcia's strides, mixed batches with falls and events across chunk boundaries, a
NaN sample, event-time gradients against central differences, and the compiled chunk's cache."""

import contextlib
import json
import math
import os
import subprocess
import sys

import pytest
import torch
from test_hybrid import V0, V_STAR, Ball, E, G, bounce_times, dropped

import plants.chunked as chunked
from plants import SimplestWalker, SwingLegPD
from plants import compiled as compiled_chunks
from plants.chunked import _compaction, event_slots, first_event_chunked, simulate_chunked
from plants.hybrid import first_event, simulate
from plants.walker import _context, _held, poincare_point, system_of
from torchfield.integrators import get_integrator
from train.walker.controllers import walker as chapter_walker

_quiet = contextlib.nullcontext
FIELDS = ("observed", "y", "event_times", "event_states", "events", "stopped", "stop_step")


def assert_same(a, b, atol=1e-10):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        if x.dtype in (torch.bool, torch.long):
            assert torch.equal(x, y), name
        else:
            torch.testing.assert_close(x, y, rtol=0, atol=atol, equal_nan=True, msg=name)


def walked_both_ways(walker, v, *, steps=333, record_hip=False, **chunked_options):
    """The walk from ``v`` on the reference simulator and in chunks (``chunked_options``), 0.01 s steps."""
    system = system_of(walker)
    with torch.no_grad(), _held(walker):
        y, c = system.start(v)
        observe = system.recorder(record_hip)
        ref = simulate(system, y, c, dt=0.01, steps=steps, integrator=walker.integrator, observe=observe)
        new = simulate_chunked(system, y, _context(c, y), dt=0.01, steps=steps, integrator=walker.integrator,
                               observe=observe, **chunked_options)
    return ref, new


def test_bounces_in_chunks_follow_the_geometric_series_and_the_reference(float64):
    h0 = [0.5, 1.0, 2.0]
    dt, steps = 0.01, 250
    rk4 = get_integrator("rk4")
    traj = simulate_chunked(Ball(), dropped(torch.tensor(h0)), None, dt=dt, steps=steps, integrator=rk4, chunk=7)
    for i, h in enumerate(h0):
        times, speeds = bounce_times(h, dt * steps)
        n = len(times)
        assert int(traj.events[i]) == n
        torch.testing.assert_close(traj.event_times[i, :n], torch.tensor(times), rtol=0, atol=1e-10)
        torch.testing.assert_close(traj.event_states[i, :n, 1], torch.tensor(speeds), rtol=0, atol=1e-10)
    assert traj.events.tolist() == [9, 4, 3]
    reference = simulate(Ball(), dropped(torch.tensor(h0)), None, dt=dt, steps=steps, integrator=rk4)
    assert_same(traj, reference)


def test_first_impact_in_chunks_is_the_free_fall_time_with_its_gradient(float64):
    h0 = torch.tensor([0.05, 0.3, 1.0, 2.5], requires_grad=True)
    y_plus, t_hit, missed = first_event_chunked(Ball(), dropped(h0), None, dt=0.01, max_time=2.0,
                                                integrator=get_integrator("rk4"), chunk=5)
    h = h0.detach()
    assert not missed.any()
    torch.testing.assert_close(t_hit.detach(), torch.sqrt(2 * h / G), rtol=0, atol=1e-12)
    torch.testing.assert_close(y_plus[:, 1].detach(), E * torch.sqrt(2 * G * h), rtol=0, atol=1e-12)
    dt_dh, = torch.autograd.grad(t_hit.sum(), h0, retain_graph=True)
    torch.testing.assert_close(dt_dh, 1 / torch.sqrt(2 * G * h), rtol=1e-9, atol=0)
    dv_dh, = torch.autograd.grad(y_plus[:, 1].sum(), h0)
    torch.testing.assert_close(dv_dh, E * G / torch.sqrt(2 * G * h), rtol=1e-9, atol=0)


@pytest.mark.parametrize("method, dt", [("dop853", 0.4), ("dopri5", 0.1)])
def test_an_event_whose_newton_steps_have_not_converged_takes_one_more(method, dt, float64, monkeypatch):
    """With a single fixed Newton step the last update is still far from rounding level, so the
    checked finish takes another step; the strides equal the reference's converged ones."""
    walker = SimplestWalker(gamma=0.009, method=method)
    v = torch.tensor([V_STAR, (0.19, -0.2), (0.21, -0.19), (0.25, -0.1)])
    system = system_of(walker)
    y, c = system.start(v)
    ref = first_event(system, y, c, dt=dt, max_time=walker.max_step_time, integrator=walker.integrator)
    taken = []
    finish = chunked._state_at

    def counted(*args):
        out = finish(*args)
        s, s_last, hit = args[5], args[6], args[8]
        taken.append(bool((((s - s_last).abs() > chunked.CONVERGED * dt) & hit).any()))
        return out

    monkeypatch.setattr(chunked, "_state_at", counted)
    new = first_event_chunked(system, y, _context(c, y), dt=dt, max_time=walker.max_step_time,
                              integrator=walker.integrator, newton=1)
    assert any(taken)  # the extra step ran
    for a, b in zip(ref, new):
        torch.testing.assert_close(b, a, rtol=0, atol=1e-10, equal_nan=True)


@pytest.mark.parametrize("method", ["rk4", "euler", "dopri5"])
def test_strides_from_garcias_points_equal_the_reference(method, float64):
    walker = SimplestWalker(gamma=0.009, method=method)
    v = torch.tensor([V_STAR, (0.19, -0.2), (0.21, -0.19), (0.25, -0.1)])
    system = system_of(walker)
    y, c = system.start(v)
    ref = first_event(system, y, c, dt=0.01, max_time=walker.max_step_time, integrator=walker.integrator)
    new = first_event_chunked(system, y, _context(c, y), dt=0.01, max_time=walker.max_step_time,
                              integrator=walker.integrator, chunk=16)
    for a, b in zip(ref, new):
        torch.testing.assert_close(b, a, rtol=0, atol=1e-10, equal_nan=True)
    if method == "rk4":  # Garcia's point is the passive gait's fixed point
        v_next, _, fallen = walker.stride(v[:1])
        assert not fallen.any()
        torch.testing.assert_close(v_next, v[:1], rtol=0, atol=1e-7)


@pytest.mark.parametrize("name", ["sf", "osm", "smnf"])
def test_a_mixed_batch_in_chunks_equals_the_reference(name, float64):
    # strides of different lengths, a start that falls, a start that never strikes before the end;
    # chunks of 5 steps put strikes and the fall at every offset of a chunk, some on its boundary
    v = torch.tensor([V0, (0.1, -0.2), (0.3, -0.05), (0.5, -0.5), (0.15, -0.3)])
    ref, new = walked_both_ways(chapter_walker(name), v, chunk=5)
    assert ref.stopped.any() and not ref.stopped.all()
    assert len(set(ref.events.tolist())) > 2
    assert_same(new, ref)


@pytest.mark.parametrize("alone", [0, 2])
@pytest.mark.parametrize("name", ["osm", "smnf"])
def test_a_batch_run_in_blocks_of_its_live_rows_equals_the_reference(name, alone, float64):
    """Eleven walkers in blocks of 3 rows: the live ones are repacked after every chunk of 5 steps
    as others fall (one at once, more later), and the last block is padded, or (``alone=2``)
    its one or two rows run one by one."""
    g = torch.Generator().manual_seed(2)
    spread = torch.stack([0.05 + 0.4 * torch.rand(6, generator=g), -0.05 - 0.45 * torch.rand(6, generator=g)], 1)
    v = torch.cat([torch.tensor([V0, (0.1, -0.2), (0.5, -0.5), (0.15, -0.3), (0.3, -0.05)]), spread])
    walker = chapter_walker(name)
    sizes = []

    def runner(fn, calls):  # records the batch sizes each chunk call is made at
        def run(*args):
            sizes.append(args[0].shape[0])
            return fn(*args)
        return run

    ref, new = walked_both_ways(walker, v, record_hip=True, chunk=5, block=3, alone=alone, runner=runner)
    assert 2 < int(ref.stopped.sum()) < 9 and len(set(ref.stop_step.tolist())) > 3
    assert_same(new, ref)
    assert set(sizes) == ({1, 3} if alone else {3})
    system = system_of(walker)
    y, c = system.start(v)
    with pytest.raises(ValueError, match="block"):
        simulate_chunked(system, y, _context(c, y), dt=0.01, steps=3, integrator=walker.integrator, block=0)
    with pytest.raises(ValueError, match="alone"):
        simulate_chunked(system, y, _context(c, y), dt=0.01, steps=3, integrator=walker.integrator, block=3,
                         alone=-1)


def test_compaction_gathers_each_groups_hitting_rows_in_order():
    hit = torch.tensor([0, 1, 0, 1, 1, 0, 0, 0, 1, 0, 0, 0], dtype=torch.bool)  # 3 groups of 4 rows
    index, used, dest = _compaction(hit, groups=3, slots=2)
    assert index.tolist() == [1, 3, 4, 4, 8, 8]  # a free slot repeats its group's first row
    assert used.tolist() == [True, True, True, False, True, False]
    assert dest.tolist() == [1, 3, 4, 12, 8, 12]  # free slots write to the spare row
    assert event_slots(2) == 2 and event_slots(40) == 3 and event_slots(400) == 25


@pytest.mark.parametrize("name", ["osm", "smnf"])
def test_event_work_on_gathered_rows_equals_the_reference(name, float64, monkeypatch):
    """Forty walkers, some falling: the hitting rows of a step gathered into three slots, and the
    whole batch where more hit at once (a dozen identical starts strike together)."""
    g = torch.Generator().manual_seed(5)
    spread = torch.stack([0.05 + 0.3 * torch.rand(26, generator=g), -0.05 - 0.35 * torch.rand(26, generator=g)], 1)
    v = torch.cat([torch.tensor([V0] * 12 + [(0.5, -0.5), (0.3, -0.05)]), spread])  # the third falls at once
    branches = {3: 0, 40: 0}  # event work on three gathered rows, on all forty
    original = chunked._events

    def counted(system, integrator, dt, y, *rest):
        branches[y.shape[0]] += 1
        return original(system, integrator, dt, y, *rest)

    monkeypatch.setattr(chunked, "_events", counted)
    ref, new = walked_both_ways(chapter_walker(name), v, chunk=16)
    assert branches[3] > 10 and branches[40] >= 1
    assert ref.stopped.any() and not ref.stopped.all()
    assert_same(new, ref)


def test_the_default_walk_equals_the_reference_walk(float64):
    walker = chapter_walker("smnf")
    v = torch.tensor([V0, (0.3, -0.05)])
    with torch.no_grad():
        record = walker.rollout(v, 3.0)  # the default path: branch-free chunks
    system = system_of(walker)
    with torch.no_grad(), _held(walker):
        y, c = system.start(v)
        ref = simulate(system, y, c, dt=0.01, steps=300, integrator=walker.integrator,
                       observe=system.recorder(False))
    torch.testing.assert_close(record.states, ref.observed[:, :, :4], rtol=0, atol=1e-10)
    torch.testing.assert_close(record.effort, ref.y[:, 4], rtol=0, atol=1e-10)
    torch.testing.assert_close(record.poincare, ref.event_states[:, :, [0, 2]], rtol=0, atol=1e-10, equal_nan=True)
    assert record.fallen.tolist() == ref.stopped.tolist()


def test_a_nan_sample_leaks_into_neither_the_others_values_nor_their_gradients(float64):
    k = torch.tensor([60.0, 100.0, 150.0], requires_grad=True)
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(k))
    system = system_of(walker)
    v = torch.tensor([V0, (0.1, -0.2), (0.15, -0.3)])
    y, c = system.start(v)
    y = y.clone()
    y[2, 2] = math.nan  # the third walker's state is NaN from the start
    traj = simulate_chunked(system, y, c, dt=0.01, steps=200, integrator=walker.integrator, chunk=8)
    assert traj.stopped.tolist() == [False, False, True]
    grad, = torch.autograd.grad(traj.y[:2, 4].sum(), k)
    clean = simulate_chunked(system, y[:2], c[:2], dt=0.01, steps=200, integrator=walker.integrator, chunk=8)
    torch.testing.assert_close(traj.y[:2], clean.y, rtol=0, atol=0)
    alone, = torch.autograd.grad(clean.y[:, 4].sum(), k)
    assert torch.isfinite(grad).all() and grad[2] == 0
    torch.testing.assert_close(grad, alone, rtol=1e-12, atol=0)


def test_event_time_gradients_in_chunks_match_central_differences(float64):
    eps = 1e-6
    rk4 = get_integrator("rk4")

    def stride(v, gamma=0.009):
        walker = SimplestWalker(gamma=gamma)
        system = system_of(walker)
        y, c = system.start(v)
        y_plus, t, _ = first_event_chunked(system, y, _context(c, y), dt=0.01, max_time=10.0, integrator=rk4,
                                           chunk=16)
        return poincare_point(y_plus), t

    v0 = torch.tensor([V_STAR], requires_grad=True)
    _, step_time = stride(v0)
    dtime_dv, = torch.autograd.grad(step_time.sum(), v0)
    gamma = torch.tensor(0.009, requires_grad=True)
    walker = SimplestWalker(gamma=0.009)
    walker.gamma.requires_grad_()
    system = system_of(walker)
    y, c = system.start(v0.detach())
    y_plus, _, _ = first_event_chunked(system, y, _context(c, y), dt=0.01, max_time=10.0, integrator=rk4, chunk=16)
    dv_dgamma, = torch.autograd.grad(y_plus[:, 2].sum(), walker.gamma)
    with torch.no_grad():
        fd_v = torch.stack([(stride(v0 + e)[1] - stride(v0 - e)[1]) / (2 * eps)
                            for e in eps * torch.eye(2)[:, None, :]], dim=1)
        fd_gamma = (stride(v0, 0.009 + eps)[0][:, 1] - stride(v0, 0.009 - eps)[0][:, 1]) / (2 * eps)
    del gamma
    torch.testing.assert_close(dtime_dv, fd_v, rtol=1e-6, atol=0)
    assert dv_dgamma.item() == pytest.approx(fd_gamma.item(), rel=1e-6)


def test_effort_gradient_wrt_gains_in_chunks_matches_central_differences(float64):
    v = torch.tensor([V0]).repeat(3, 1)
    k = torch.tensor([60.0, 100.0, 150.0], requires_grad=True)

    def effort(gains):
        walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(gains))
        system = system_of(walker)
        y, c = system.start(v)
        return simulate_chunked(system, y, c, dt=0.01, steps=500, integrator=walker.integrator, chunk=9)

    traj = effort(k)
    assert (traj.events >= 5).all() and not traj.stopped.any()
    grad, = torch.autograd.grad(traj.y[:, 4].sum(), k)
    eps = 1e-4
    with torch.no_grad():
        up, down = effort(k.detach() + eps), effort(k.detach() - eps)
    torch.testing.assert_close(grad, (up.y[:, 4] - down.y[:, 4]) / (2 * eps), rtol=1e-6, atol=0)


def test_refused_steps_and_chunks():
    walker = SimplestWalker()
    system = system_of(walker)
    y, c = system.start(torch.tensor([V_STAR], dtype=torch.float32))
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="`chunk`"):
            simulate_chunked(system, y, _context(c, y), dt=0.01, steps=10, integrator=walker.integrator, chunk=bad)
    with pytest.raises(ValueError, match="`steps`"):
        simulate_chunked(system, y, _context(c, y), dt=0.01, steps=-1, integrator=walker.integrator)


COMPILED_WALK = """
import sys, torch
torch.set_default_dtype(torch.float64)
from plants import SimplestWalker, SwingLegPD, compiled
built = []
original = compiled._build
compiled._build = lambda *a: (built.append(1), original(*a))[1]
walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(100.0))
with torch.no_grad():
    record = walker.rollout(torch.tensor([[0.02, -0.39], [0.1, -0.2]]), 2.0)
    walker.gamma.fill_(0.006)  # 0-d values the program was built on: it must read them, not keep them
    walker.hip.law.k.fill_(60.0)
    other = walker.rollout(torch.tensor([[0.02, -0.39], [0.1, -0.2]]), 2.0)
import json
print(json.dumps({"built": len(built), "effort": record.effort.tolist(), "strikes": int(record.strikes.sum()),
                  "other": other.effort.tolist()}))
"""


@pytest.mark.xdist_group("compiled_chunk")
def test_a_compiled_walk_equals_the_eager_one_and_a_second_process_loads_it(tmp_path, float64):
    env = {**os.environ, "TORCHFIELD_COMPILE": "always", "TORCHFIELD_CACHE": str(tmp_path), "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.getcwd()}
    runs = [subprocess.run([sys.executable, "-c", COMPILED_WALK], env=env, capture_output=True, text=True,
                           timeout=600, cwd=str(tmp_path), check=False) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr[-2000:]
        assert "could not be compiled" not in run.stderr
    first, second = (json.loads(r.stdout.strip().splitlines()[-1]) for r in runs)
    assert first["built"] == 1 and second["built"] == 0  # the second process loads the first one's chunk
    assert len(list(tmp_path.glob("*.pt2"))) == 1
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(100.0))
    with torch.no_grad():
        eager = walker.rollout(torch.tensor([[0.02, -0.39], [0.1, -0.2]]), 2.0)
    torch.testing.assert_close(torch.tensor(first["effort"]), eager.effort, rtol=1e-12, atol=0)
    walker = SimplestWalker(gamma=0.006, hip=SwingLegPD(60.0))
    with torch.no_grad():
        other = walker.rollout(torch.tensor([[0.02, -0.39], [0.1, -0.2]]), 2.0)
    torch.testing.assert_close(torch.tensor(first["other"]), other.effort, rtol=1e-12, atol=0)
    assert not torch.allclose(other.effort, eager.effort)
    assert first["effort"] == second["effort"] and first["strikes"] == second["strikes"] == int(eager.strikes.sum())
    assert compiled_chunks.enabled() is False  # the suite itself runs eagerly


def test_short_runs_of_one_chunk_compile_once_their_eager_time_adds_up(float64, monkeypatch, tmp_path):
    """Each walk's first chunk is timed (a fake clock: one second a chunk) and its run predicted
    from it; the chunk is compiled in the run where the predictions of this process's runs of
    that chunk pass PAYOFF_SECONDS."""
    class Clock:
        now = 0.0

        def perf_counter(self):
            self.now += 1.0  # read before and after the first chunk: one second a chunk
            return self.now

    builds = []

    def build(path, *args):
        builds.append(path)
        raise RuntimeError("not compiled in the test")

    monkeypatch.setenv("TORCHFIELD_COMPILE", "1")
    monkeypatch.setenv("TORCHFIELD_CACHE", str(tmp_path))
    monkeypatch.setattr(compiled_chunks, "time", Clock())
    monkeypatch.setattr(compiled_chunks, "_build", build)
    monkeypatch.setattr(compiled_chunks, "PAYOFF_SECONDS", 10.0)
    monkeypatch.setattr(compiled_chunks, "_SPENT", {})
    monkeypatch.setattr(compiled_chunks, "_LOADED", {})
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(100.0))
    v = torch.tensor([V0])
    seen = []
    for _ in range(4):
        with torch.no_grad(), pytest.warns(RuntimeWarning) if len(seen) == 2 else _quiet():
            walker.rollout(v, 1.28)  # 128 steps: 4 chunks, predicted 4 s a walk
        seen.append(len(builds))
    assert seen == [0, 0, 1, 1]  # 4 s, 8 s: eager; 12 s: compiled (here it fails, and runs eagerly since)


class _Exported(Exception):
    """Raised after a chunk's export, in place of the (slow) compile."""


@pytest.mark.parametrize("name", ["sf", "osm"])
def test_a_single_walkers_chunk_exports(name, float64, monkeypatch, tmp_path):
    """A batch of one: the gain map's finiteness check stays out of the trace, and torch.cond
    takes both branches' (1, D) outputs in one layout; either failure left the chunk eager."""
    exported = []

    def export_only(path, owner, fn, steps, held, names, inputs):
        torch.export.export(compiled_chunks._Chunk(owner, fn, steps, held, names), tuple(inputs), strict=False)
        exported.append(name)
        raise _Exported

    monkeypatch.setenv("TORCHFIELD_COMPILE", "always")
    monkeypatch.setenv("TORCHFIELD_CACHE", str(tmp_path))
    monkeypatch.setattr(compiled_chunks, "_build", export_only)
    monkeypatch.setattr(compiled_chunks, "_LOADED", {})
    walker = chapter_walker(name)
    with torch.no_grad(), pytest.warns(RuntimeWarning, match="_Exported"):
        record = walker.rollout(torch.tensor([V0]), 0.32)  # one chunk, then eagerly
    assert exported == [name]
    assert bool(torch.isfinite(record.effort).all())


def test_the_programs_own_flattening_matches_pytrees():
    """A chunk's inputs are flattened, and its outputs rebuilt, without pytree's general walk; in
    the same order and structure as pytree, and anything but tensors in tuples and lists is
    refused (the chunk then runs eagerly, as it did when pytree found a leaf that was not a tensor)."""
    from torch.utils import _pytree as pytree

    a, b, c = torch.zeros(2), torch.ones(3, 1), torch.arange(4)
    value = (a, (b, (c,)), [a, b])
    leaves = []
    shapes = compiled_chunks._shapes(value, leaves)
    assert len(leaves) == 5 and all(x is y for x, y in zip(leaves, pytree.tree_leaves(value), strict=True))
    assert compiled_chunks._shapes((torch.zeros(2), (torch.ones(3, 1), (c,)), [a, b]), []) == shapes
    assert compiled_chunks._shapes((torch.zeros(3), (b, (c,)), [a, b]), []) != shapes
    assert compiled_chunks._shapes((a.double(), (b, (c,)), [a, b]), []) != shapes
    assert compiled_chunks._shapes((a, [b, (c,)], [a, b]), []) != shapes
    for bad in ((a, 3), (a, None), (a, {"x": b})):
        with pytest.raises(TypeError):
            compiled_chunks._shapes(bad, [])
    out = (a, (b, None), None, (c, (a,)))
    flat, spec = pytree.tree_flatten(out)
    rebuilt = compiled_chunks._builder(spec)(iter(flat))
    assert pytree.tree_structure(rebuilt) == spec
    assert all(x is y for x, y in zip(pytree.tree_leaves(rebuilt), flat, strict=True))
    named = {"x": a, "y": (b, c)}  # another node type: pytree's own unflatten
    flat, spec = pytree.tree_flatten((named, c))
    rebuilt = compiled_chunks._builder(spec)(iter(flat))
    assert rebuilt[0]["y"][1] is c and rebuilt[1] is c
