"""torchfield.dft's elements against closed forms and numpy, files round trip, batches and gradients."""

import json
import math

import numpy as np
import pytest
import torch

from torchfield import dft
from torchfield.dft import counter, native


def numpy_lateral(u, weights, left, right, circular):
    """``c_i = sum_d w(d) u_(i + d)``, written out cell by cell."""
    n = len(u)
    out = np.zeros(n)
    for i in range(n):
        for k, d in enumerate(range(-left, right + 1)):
            j = i + d
            if circular:
                out[i] += weights[k] * u[j % n]
            elif 0 <= j < n:
                out[i] += weights[k] * u[j]
    return out


def one(element, *inputs, steps=1):
    """Step a lone element on fixed inputs (float64 tensors ``(rows, cols)``); its components after."""
    p = {k: v.detach() for k, v in element.params().items()}
    prep = element.prepare(p)
    state = element.start(p, prep, torch.zeros(1, dtype=torch.float64))
    for _ in range(steps):
        state = {**state, **element.step(p, prep, [x[None] for x in inputs], state, 1.0, None)}
    return {k: v[0] for k, v in state.items()}


@pytest.mark.parametrize("n, sigma, circular, normalized", [(100, 5.0, True, True), (101, 3.0, True, False),
                                                           (30, 4.0, False, True), (8, 3.0, True, True),
                                                           (7, 2.0, False, False)])
def test_a_1d_kernel_is_the_truncated_sum_cosivina_defines(n, sigma, circular, normalized):
    cut = 5.0
    r = math.ceil(cut * sigma)
    left, right = (min(r, (n - 1) // 2), min(r, math.ceil((n - 1) / 2))) if circular else (min(r, n - 1),) * 2
    g = np.exp(-0.5 * (np.arange(-left, right + 1) / sigma) ** 2)
    if normalized:
        g /= g.sum()
    u = np.random.default_rng(0).normal(size=n)
    k = dft.GaussKernel1D("k", size=[1, n], sigma=sigma, amplitude=2.5, circular=int(circular),
                          normalized=int(normalized), cutoffFactor=cut, dtype=torch.float64)
    out = one(k, torch.tensor(u)[None])["output"][0].numpy()
    np.testing.assert_allclose(out, numpy_lateral(u, 2.5 * g, left, right, circular), rtol=0, atol=1e-13)


def test_a_2d_kernel_is_a_pass_down_the_columns_then_along_the_rows():
    u = np.random.default_rng(1).normal(size=(12, 9))
    k = dft.GaussKernel2D("k", size=[12, 9], sigmaY=1.5, sigmaX=2.0, amplitude=3.0, circularY=1, circularX=0,
                          normalized=1, cutoffFactor=2, dtype=torch.float64)
    gy = np.exp(-0.5 * (np.arange(-3, 4) / 1.5) ** 2)
    gx = np.exp(-0.5 * (np.arange(-4, 5) / 2.0) ** 2)
    down = np.stack([numpy_lateral(u[:, j], 3.0 * gy / gy.sum(), 3, 3, True) for j in range(9)], axis=1)
    along = np.stack([numpy_lateral(down[i], gx / gx.sum(), 4, 4, False) for i in range(12)])
    np.testing.assert_allclose(one(k, torch.tensor(u))["output"].numpy(), along, rtol=0, atol=1e-13)


def test_the_fft_kernel_is_a_circular_convolution_over_the_whole_field():
    n = 16
    u = np.random.default_rng(2).normal(size=n)
    k = dft.KernelFFT("k", size=[1, n], sigmaExc=2.0, amplitudeExc=4.0, sigmaInh=5.0, amplitudeInh=1.5,
                      amplitudeGlobal=-0.1, normalized=1, dtype=torch.float64)
    d = np.minimum(np.arange(n), n - np.arange(n))  # distance round the ring, offsets 0..n/2 then back
    d = np.concatenate([np.arange(0, n // 2 + 1), np.arange(-((n - 1) // 2), 0)])
    exc, inh = np.exp(-0.5 * (d / 2.0) ** 2), np.exp(-0.5 * (d / 5.0) ** 2)
    w = 4.0 * exc / exc.sum() - 1.5 * inh / inh.sum() - 0.1
    expected = np.array([sum(w[m] * u[(i - d[m]) % n] for m in range(n)) for i in range(n)])
    np.testing.assert_allclose(one(k, torch.tensor(u)[None])["output"][0].numpy(), expected, rtol=0, atol=1e-12)


def test_a_2d_fft_kernel_with_one_width_uses_it_in_both_dimensions_for_every_variant():
    """One width for both dimensions (not one a dimension), in a batch where each variant has its
    own: each variant as its own run with the width written twice."""
    def architecture(sigma):
        return dft.Architecture([
            dft.GaussStimulus2D("s", size=[4, 6], sigmaY=1.0, sigmaX=1.0, amplitude=3.0, positionY=2.0, positionX=3.0,
                                dtype=torch.float64),
            dft.NeuralField("u", size=[4, 6], tau=5.0, h=-1.0, dtype=torch.float64),
            dft.KernelFFT("k", size=[4, 6], sigmaExc=sigma, amplitudeExc=2.0, dtype=torch.float64),
        ], {"u": [("s", ""), ("k", "")], "k": [("u", "output")]})

    widths = [1.0, 2.0, 3.0]
    with torch.no_grad():
        batch = architecture(1.5).run(5, batch=3, overrides={"k.sigmaExc": torch.tensor(widths, dtype=torch.float64)})
        for i, w in enumerate(widths):
            alone = architecture([w, w]).run(5)["u"]
            torch.testing.assert_close(batch["u"][:, i], alone.reshape(5, 4, 6), rtol=0, atol=1e-14)
        assert not torch.equal(batch["u"][:, 0], batch["u"][:, 2])


def test_lateral_interactions_add_the_global_sum_and_expose_it():
    u = torch.tensor(np.random.default_rng(3).normal(size=(1, 20)))
    k = dft.LateralInteractions1D("k", size=[1, 20], sigmaExc=2.0, amplitudeExc=1.0, sigmaInh=4.0,
                                  amplitudeInh=0.5, amplitudeGlobal=-0.25, cutoffFactor=3, dtype=torch.float64)
    hat = dft.MexicanHatKernel1D("h", size=[1, 20], sigmaExc=2.0, amplitudeExc=1.0, sigmaInh=4.0, amplitudeInh=0.5,
                                 cutoffFactor=3, dtype=torch.float64)
    out = one(k, u)
    assert out["fullSum"].item() == pytest.approx(float(u.sum()), abs=1e-13)
    torch.testing.assert_close(out["output"], one(hat, u)["output"] - 0.25 * u.sum(), rtol=0, atol=1e-13)


def test_a_field_steps_by_euler_from_rest():
    f = dft.NeuralField("f", size=[1, 3], tau=4.0, h=-2.0, beta=3.0, dtype=torch.float64)
    s = torch.tensor([[1.0, 2.0, 5.0]], dtype=torch.float64)
    u = np.full(3, -2.0)
    for _ in range(7):
        u = u + 1 / 4 * (-u - 2.0 + s[0].numpy())
    out = one(f, s, steps=7)
    np.testing.assert_allclose(out["activation"][0].numpy(), u, rtol=0, atol=1e-14)
    np.testing.assert_allclose(out["output"][0].numpy(), 1 / (1 + np.exp(-3 * u)), rtol=0, atol=1e-15)


def test_a_memory_trace_builds_where_active_and_decays_elsewhere():
    trace = dft.MemoryTrace("m", size=[1, 2], tauBuild=10.0, tauDecay=40.0, threshold=0.5, dtype=torch.float64)
    on = torch.tensor([[0.9, 0.2]], dtype=torch.float64)
    built = one(trace, on, steps=25)["output"][0]
    assert built[0].item() == pytest.approx(0.9 * (1 - (1 - 1 / 10) ** 25), abs=1e-14)
    assert built[1].item() == 0.0
    p = trace.params()
    state = trace.start(p, {}, torch.zeros(1, dtype=torch.float64))
    state["output"] = torch.tensor([[[1.0, 1.0]]], dtype=torch.float64)
    mixed = trace.step(p, {}, [torch.tensor([[[0.0, 0.7]]], dtype=torch.float64)], state, 1.0, None)["output"]
    assert mixed[0, 0].tolist() == pytest.approx([1 - 1 / 40, 1 + (0.7 - 1) / 10], abs=1e-15)
    idle = trace.step(p, {}, [torch.zeros(1, 1, 2, dtype=torch.float64)], state, 1.0, None)["output"]
    assert torch.equal(idle, state["output"])  # nothing active: cosivina leaves the trace as it is


def test_sums_transposes_and_expansions_as_cosivina_shapes_them():
    x = torch.arange(12.0, dtype=torch.float64).reshape(3, 4)
    sums = one(dft.SumAllDimensions("s", size=[3, 4]), x)
    assert sums["verticalSum"].tolist() == [x.sum(0).tolist()] and sums["horizontalSum"].tolist() == [x.sum(1).tolist()]
    assert sums["fullSum"].item() == 66.0
    assert one(dft.SumDimension("d", sumDimensions=2, size=[3, 1], amplitude=2.0, dtype=torch.float64),
               x)["output"][:, 0].tolist() == (2 * x.sum(1)).tolist()
    assert one(dft.SumDimension("d", sumDimensions=[1, 2], size=[1, 1], dtype=torch.float64), x)["output"].item() == 66
    assert torch.equal(one(dft.Transpose("t", size=[4, 3]), x)["output"], x.T)
    row = torch.arange(4.0, dtype=torch.float64)[None]
    assert torch.equal(one(dft.ExpandDimension2D("e", expandDimension=1, size=[3, 4]), row)["output"], row.expand(3, 4))
    column = torch.arange(3.0, dtype=torch.float64)[None]
    assert torch.equal(one(dft.ExpandDimension2D("e", expandDimension=2, size=[3, 4]), column)["output"],
                       column.T.expand(3, 4))


def test_stimuli_are_gaussians_round_the_ring():
    s = dft.GaussStimulus1D("s", size=[1, 10], sigma=1.5, amplitude=2.0, position=9.0, circular=1, dtype=torch.float64)
    x = np.arange(1, 11)
    d = (x - 9.0 + 5) % 10 - 5
    np.testing.assert_allclose(one(s)["output"][0].numpy(), 2.0 * np.exp(-0.5 * (d / 1.5) ** 2), atol=1e-15)
    s2 = dft.GaussStimulus2D("s", size=[4, 6], sigmaY=1.0, sigmaX=2.0, amplitude=3.0, positionY=2, positionX=5,
                             circularY=0, circularX=0, dtype=torch.float64)
    gy, gx = np.exp(-0.5 * (np.arange(1, 5) - 2.0) ** 2), np.exp(-0.5 * ((np.arange(1, 7) - 5.0) / 2) ** 2)
    np.testing.assert_allclose(one(s2)["output"].numpy(), 3.0 * np.outer(gy, gx), atol=1e-15)


def small(dtype=torch.float64) -> dft.Architecture:
    """A one-layer field: a stimulus, the field, its kernel (after it, so read a step late), noise."""
    return dft.Architecture([
        dft.GaussStimulus1D("stimulus", size=[1, 24], sigma=3.0, amplitude=6.0, position=8.3, dtype=dtype),
        dft.NeuralField("field u", size=[1, 24], tau=5.0, h=-3.0, beta=2.0, dtype=dtype),
        dft.LateralInteractions1D("u -> u", size=[1, 24], sigmaExc=2.0, amplitudeExc=4.0, sigmaInh=5.0,
                                  amplitudeInh=2.0, amplitudeGlobal=-0.05, cutoffFactor=3, dtype=dtype),
        dft.NormalNoise("noise", size=[1, 24], amplitude=0.3, dtype=dtype),
    ], {"field u": [("stimulus", ""), ("u -> u", "output"), ("noise", "")], "u -> u": [("field u", "output")]})


def test_a_kernel_after_the_field_is_read_a_step_late():
    arch = small()
    out = arch.run(2, record=["field u", ("u -> u", "output")], overrides={"noise.amplitude": 0.0})
    stimulus = arch["stimulus"].start(arch["stimulus"].params(), {}, torch.zeros(1, dtype=torch.float64))["output"]
    first = -3.0 + 0.2 * stimulus[0].detach()  # from rest, and the kernel's output still 0 in step 1
    torch.testing.assert_close(out["field u"][0], first, rtol=0, atol=1e-14)
    assert out["u -> u.output"][0].abs().sum() > 0


def test_a_run_of_no_steps_and_a_label_asked_for_twice():
    arch = small()
    with torch.no_grad():
        for compiled in (False, True):
            empty = arch.run(0, compiled=compiled)
            assert empty["field u"].shape == (0, 1, 24) and empty["run"].steps == 0
        assert arch.run(0, batch=3)["field u"].shape == (0, 3, 1, 24)
        twice = arch.run(4, record=["field u", "field u", ("u -> u", "output"), ("u -> u", "output")],
                         overrides={"noise.amplitude": 0.0})
        once = arch.run(4, record=["field u"], overrides={"noise.amplitude": 0.0})
    assert set(twice) == {"field u", "u -> u.output", "run"}
    assert twice["field u"].shape == (4, 1, 24) and torch.equal(twice["field u"], once["field u"])


def test_save_then_load_gives_the_same_architecture_and_trajectory(tmp_path):
    arch = small()
    path = arch.save(tmp_path / "small.json")
    back = dft.load(path, dtype=torch.float64)
    assert dft.to_dict(back) == dft.to_dict(arch) == json.loads(path.read_text())
    a = arch.run(30, generator=torch.Generator().manual_seed(4))["field u"]
    b = back.run(30, generator=torch.Generator().manual_seed(4))["field u"]
    assert torch.equal(a, b)


def test_batched_variants_equal_separate_runs():
    arch = small()
    h = torch.tensor([-3.0, -1.5, -4.0], dtype=torch.float64)
    amp = torch.tensor([4.0, 6.0, 0.0], dtype=torch.float64)
    width = torch.tensor([2.0, 1.0, 3.5], dtype=torch.float64)  # each variant keeps its own reach
    overrides = {"field u.h": h, "u -> u.amplitudeExc": amp, "u -> u.sigmaExc": width,
                 "noise.amplitude": torch.zeros(3, dtype=torch.float64)}
    together = arch.run(40, batch=3, overrides=overrides)["field u"]
    for i in range(3):
        alone = arch.run(40, overrides={"field u.h": h[i], "u -> u.amplitudeExc": amp[i], "u -> u.sigmaExc": width[i],
                                        "noise.amplitude": 0.0})
        torch.testing.assert_close(together[:, i], alone["field u"], rtol=0, atol=1e-12)


def test_a_run_goes_on_from_where_another_stopped_and_changes_apply_at_their_step():
    arch = small()
    zero = {"noise.amplitude": 0.0}
    whole = arch.run(20, overrides=zero)["field u"]
    half = arch.run(10, overrides=zero)
    rest = arch.run(10, start=half["run"])["field u"]
    torch.testing.assert_close(torch.cat([half["field u"], rest]), whole, rtol=0, atol=0)
    changed = arch.run(20, overrides=zero, changes={11: {"stimulus.amplitude": 0.0}})["field u"]
    assert torch.equal(changed[:10], whole[:10]) and not torch.allclose(changed[10:], whole[10:])


def test_seeded_noise_repeats():
    arch = small()
    a = arch.run(5, generator=torch.Generator().manual_seed(1))["field u"]
    b = arch.run(5, generator=torch.Generator().manual_seed(1))["field u"]
    assert torch.equal(a, b) and not torch.equal(a, arch.run(5, generator=torch.Generator().manual_seed(2))["field u"])


def test_gradients_reach_every_continuous_parameter():
    arch = small()
    names = [("field u", "h"), ("field u", "tau"), ("u -> u", "amplitudeExc"), ("u -> u", "sigmaExc"),
             ("stimulus", "position"), ("stimulus", "sigma")]
    start = [getattr(arch[label], name).detach().clone() for label, name in names]

    def final(*values):
        overrides = {f"{label}.{name}": v for (label, name), v in zip(names, values)}
        overrides["noise.amplitude"] = torch.tensor(0.0, dtype=torch.float64)
        return arch.run(6, record=["field u"], overrides=overrides)["field u"][-1]

    assert torch.autograd.gradcheck(final, [s.requires_grad_() for s in start])
    arch.run(6, overrides={"noise.amplitude": 0.0})["field u"].sum().backward()
    assert all(getattr(arch[label], name).grad is not None for label, name in names)


@pytest.fixture(params=[True, False], ids=["C loop", "torch.compile loop"])
def loop_in_c(request, monkeypatch):
    """Compiled runs loop in generated C, or (turned off) by torch.compile."""
    monkeypatch.setattr(native, "ENABLED", request.param)
    return request.param


def test_a_compiled_run_equals_the_stacked_step_in_batches_changes_and_gradients(loop_in_c):
    """The compiled loop (no gradients) and the compiled step (gradients): the numbers of the
    eager stacked step, per-variant reaches kept, changes at the first, close and late steps."""
    arch = small()
    width = torch.tensor([2.0, 1.0, 3.5], dtype=torch.float64)
    h = torch.tensor([-3.0, -1.5, -4.0], dtype=torch.float64, requires_grad=True)
    changes = {1: {"stimulus.position": 12.0}, 9: {"u -> u.amplitudeExc": 6.0}, 11: {"stimulus.amplitude": 2.0},
               24: {"field u.tau": 7.0}, 40: {"field u.h": -1.0}}
    overrides = {"u -> u.sigmaExc": width, "field u.h": h, "noise.amplitude": 0.0}
    record = ["field u", ("u -> u", "output")]
    runs = []
    for compiled in (False, True):
        with torch.no_grad():
            looped = arch.run(25, batch=3, overrides=overrides, changes=changes, compiled=compiled, record=record)
        stepped = arch.run(25, batch=3, overrides=overrides, changes=changes, compiled=compiled, record=record)
        runs.append((looped, stepped))
    (eager, eager_grad), (looped, stepped) = runs
    for key in ("field u", "u -> u.output"):
        assert looped[key].shape == (25, 3, 1, 24)
        torch.testing.assert_close(looped[key], eager[key], rtol=0, atol=1e-12)
        torch.testing.assert_close(stepped[key], eager[key], rtol=0, atol=1e-12)
    assert looped["run"].steps == 25 and looped["run"].params["field u"]["tau"] == 7.0
    assert arch.plan().native is loop_in_c
    grads = [torch.autograd.grad(r["field u"][-1].square().sum(), h)[0] for r in (eager_grad, stepped)]
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-12, atol=1e-12)
    with torch.no_grad():  # a continued run carries on from the state it is given
        more = arch.run(5, start=looped["run"], compiled=True, record=record)["field u"]
        torch.testing.assert_close(more, arch.run(5, start=eager["run"])["field u"], rtol=0, atol=1e-12)


def test_a_compiled_run_draws_counter_noise_keyed_from_its_generator(loop_in_c):
    """Inside the compiled loop and the compiled step (which architectures with an FFT kernel
    run) alike, the noise element's output at step t is amplitude / sqrt(dt) times
    counter.normal of the run's key at t; a seed repeats it."""
    arch = small()
    arch.dt = 0.5
    seeded = lambda: torch.Generator().manual_seed(11)  # noqa: E731
    with torch.no_grad():
        looped = arch.run(12, batch=2, record=[("noise", "output")], compiled=True, generator=seeded())
        again = arch.run(12, batch=2, record=[("noise", "output")], compiled=True, generator=seeded())
        other = arch.run(12, batch=2, record=[("noise", "output")], compiled=True,
                         generator=torch.Generator().manual_seed(12))
        arch.plan().loops = False
        stepped = arch.run(12, batch=2, record=[("noise", "output")], compiled=True, generator=seeded())
    keys = counter.row_keys(counter.run_key(seeded()), torch.tensor([arch.index["noise"]]), 2)
    expected = torch.stack([counter.normal(keys, t, (1, 24), torch.float64) for t in range(1, 13)])
    expected = 0.3 / 0.5 ** 0.5 * expected
    torch.testing.assert_close(looped["noise.output"], expected, rtol=0, atol=1e-14)
    torch.testing.assert_close(stepped["noise.output"], expected, rtol=0, atol=1e-14)
    assert torch.equal(again["noise.output"], looped["noise.output"])
    assert not torch.equal(other["noise.output"], looped["noise.output"])
    assert not torch.equal(looped["noise.output"][:, 0], looped["noise.output"][:, 1])  # each variant its own


def test_compiled_runs_are_refused_where_there_is_no_stacked_step():
    arch = small()
    with pytest.raises(TypeError, match="`compiled` must be True or False"):
        arch.run(2, compiled="yes")
    with pytest.raises(ValueError, match="cannot be used with `stacked=False`"):
        arch.run(2, compiled=True, stacked=False)
    one_by_one = arch.run(2, stacked=False)["run"]
    with pytest.raises(ValueError, match="start it stacked"):
        arch.run(2, compiled=True, start=one_by_one)


def test_one_tap_kernels_and_silent_noise_keep_their_values_through_changes():
    """A kernel of width 0 is a product; noise turned silent mid-run gives zeros from then on."""
    arch = small()
    out = arch.run(6, record=[("noise", "output")], changes={4: {"noise.amplitude": 0.0}},
                   generator=torch.Generator().manual_seed(0))["noise.output"]
    assert bool((out[:3] != 0).all()) and bool((out[3:] == 0).all())
    u = torch.randn(2, 1, 9, dtype=torch.float64)
    k = dft.GaussKernel1D("k", size=[1, 9], sigma=0.0, amplitude=2.5, dtype=torch.float64)
    torch.testing.assert_close(k.step(k.params(), k.prepare(k.params()), [u], {}, 1.0, None)["output"], 2.5 * u,
                               rtol=0, atol=0)


@pytest.mark.parametrize("edit, message", [
    (lambda s: s["elements"][1].update({"class": "HebbianConnection"}), "unknown element class 'HebbianConnection'"),
    (lambda s: s["elements"][1]["input"][0].update({"label": "nowhere"}), "reads 'nowhere'"),
    (lambda s: s["elements"][1]["input"][0].update({"component": "kernel"}), "component 'kernel'"),
    (lambda s: s["elements"][1]["param"].update({"tau": "fast"}), "`tau` must be a finite number"),
    (lambda s: s["elements"][1]["param"].update({"gain": 2}), "no parameter(s) ['gain']"),
    (lambda s: s["elements"][2].update({"label": "field u"}), "'field u' is used by two elements"),
    (lambda s: s["elements"][2].update({"input": None}), "reads at least 1 input(s), got 0"),
    (lambda s: s["elements"][0]["param"].update({"size": [0, 24]}), "`size` must be [rows, cols]"),
    (lambda s: s.update({"elements": 3}), "is not a cosivina architecture"),
])
def test_bad_files_are_refused_naming_what_is_wrong(edit, message):
    data = dft.to_dict(small())
    edit(data["simulator"])
    with pytest.raises(ValueError) as error:
        dft.load(data)
    assert message in str(error.value)


def test_unreadable_files_are_refused_naming_the_file(tmp_path):
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad.json is not JSON"):
        dft.load(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="missing.json"):
        dft.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="override 'field u.gain'"):
        small().run(1, overrides={"field u.gain": 1.0})
    with pytest.raises(ValueError, match="shape"):
        small().run(1, batch=2, overrides={"field u.h": torch.zeros(3)})


def test_waves_keep_what_each_element_reads_in_file_order():
    from torchfield.dft.plan import waves

    labels = ["s", "u", "k", "n", "v"]
    inputs = {"s": [], "u": [("s", "output"), ("k", "output"), ("n", "output")], "k": [("u", "output")], "n": [],
              "v": [("k", "output")]}
    w = waves(labels, inputs)
    assert w["u"] > w["s"]  # u reads the stimulus made before it in the step
    assert w["k"] > w["u"]  # the kernel reads u's new output
    assert w["n"] >= w["u"]  # u reads the noise of the step before: the noise moves in u's wave or later
    assert w["v"] > w["k"]


def test_many_fields_of_one_shape_step_as_a_few_stacked_calls():
    elements, inputs = [], {}
    for i in range(12):
        elements += [dft.GaussStimulus1D(f"s{i}", size=[1, 30], sigma=2.0, amplitude=6.0, position=3.0 + 2 * i),
                     dft.NeuralField(f"u{i}", size=[1, 30], tau=10.0, h=-5.0, beta=100.0),
                     dft.GaussKernel1D(f"k{i}", size=[1, 30], sigma=3.0, amplitude=5.0 + i, normalized=1)]
        inputs |= {f"u{i}": [(f"s{i}", ""), (f"k{i}", "")], f"k{i}": [(f"u{i}", "output")]}
    arch = dft.Architecture([e.double() for e in elements], inputs)
    assert len(arch.plan().groups) == 3
    with torch.no_grad():
        torch.testing.assert_close(arch.run(50)["u7"], arch.run(50, stacked=False)["u7"], rtol=0, atol=1e-12)


def test_the_benchmark_configuration_loads_from_json_and_stacks(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench import dft as bench_dft

    arch = dft.load(bench_dft.benchmark_file(3, (1, 20), tmp_path), dtype=torch.float64)
    assert len(arch.elements) == 12 and len(arch.plan().groups) == 4
    assert bench_dft._agree(arch) == 0.0 and bench_dft.steps_per_second(arch, 3) > 0


def test_the_floor_counts_the_elements_a_step_cannot_skip_and_cosivina_python_is_timed_only_when_named(
        tmp_path, monkeypatch):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench import dft as bench_dft
    from bench import dft_floor

    arch = dft.load(bench_dft.benchmark_file(3, (6, 7), tmp_path), dtype=torch.float64)
    arch["n1"].amplitude.data.fill_(0.5)  # one noise element of three is not silent
    found = dft_floor.census(arch)
    assert [len(found[k]) for k in ("fields_2d", "ffts", "gauss_2d", "fields", "noises", "kernels_1d")] == \
        [3, 0, 3, 3, 1, 0]
    scene = dft.load(bench_dft.PRESETS / "presetSceneRepresentation.json", dtype=torch.float64)
    assert [len(dft_floor.census(scene)[k]) for k in ("fields_2d", "ffts", "gauss_2d")] == [6, 4, 6]
    monkeypatch.delenv("BENCH_COSIVINA_PYTHON", raising=False)
    assert bench_dft.cosivina_python(bench_dft.PRESETS / "presetSceneRepresentation.json", 10) is None


def test_fitting_recovers_resting_levels_and_amplitudes_from_a_run():
    from torchfield.dft.fitting import autograd_gradient, difference_gradient, fit

    arch = small()
    quiet = {"noise.amplitude": 0.0}
    arch["noise"].amplitude.data.zero_()
    names = ["field u.h", "u -> u.amplitudeExc", "stimulus.amplitude"]
    truth = {"field u.h": -3.0, "u -> u.amplitudeExc": 4.0, "stimulus.amplitude": 6.0}
    with torch.no_grad():
        data = {"field u": arch.run(30, overrides=quiet)["field u"]}
    start = {"field u.h": -3.9, "u -> u.amplitudeExc": 2.8, "stimulus.amplitude": 7.8}  # 30% off
    found = fit(arch, data, names, steps=30, start=start, iterations=150, lr=0.05)
    assert found.losses[-1] < 1e-4 * found.losses[0]
    assert all(abs(found.values[n] - truth[n]) < 0.02 * abs(truth[n]) for n in names)
    _, exact = autograd_gradient(lambda f: ((arch.run(30, overrides={n: f[i] * start[n] for i, n in
                                                                    enumerate(names)})["field u"] - data["field u"])
                                            ** 2).mean(), torch.ones(3, dtype=torch.float64))
    _, approx = difference_gradient(lambda f: ((arch.run(30, overrides={n: f[i] * start[n] for i, n in
                                                                       enumerate(names)})["field u"] - data["field u"])
                                               ** 2).mean(), torch.ones(3, dtype=torch.float64))
    torch.testing.assert_close(exact, approx, rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="'field u.gain'"):
        fit(arch, data, ["field u.gain"], steps=30)
