"""Kernels of one shape that feed one field, applied by the C loop once to the sum of their
inputs (torchfield.dft.fusion): the same numbers as the stacked step and as the kernels applied
one by one, the state at the end of every call as each kernel leaves it, and no sum where a
field, a write or a record could tell the difference."""

import pytest
import torch

from torchfield import dft
from torchfield.dft import fusion, native

F64 = torch.float64


def architecture(between: str = "", cols: int = 10) -> dft.Architecture:
    """Two 2D fields feeding a third through a lateral kernel and two Gaussian kernels of one
    shape, and three 1D kernels of one shape (one a lateral kernel with a global term) feeding a
    1D field from rows, a broadcast row and a 2D field's sums."""
    rows, n = 12, cols
    e = [dft.GaussStimulus2D("s", size=[rows, cols], sigmaY=2.0, sigmaX=2.0, amplitude=7.0, positionY=4.0,
                             positionX=3.0, dtype=F64),
         dft.NeuralField("a", size=[rows, cols], tau=5.0, h=-2.0, beta=2.0, dtype=F64),
         dft.NeuralField("b", size=[rows, cols], tau=7.0, h=-1.0, beta=3.0, dtype=F64),
         dft.NeuralField("c", size=[rows, cols], tau=6.0, h=-3.0, beta=1.5, dtype=F64),
         dft.NeuralField("u", size=[1, n], tau=4.0, h=-2.0, beta=3.0, dtype=F64),
         dft.LateralInteractions2D("c->c", size=[rows, cols], sigmaExcY=1.5, sigmaExcX=2.0, amplitudeExc=2.0,
                                   amplitudeInh=0.0, amplitudeGlobal=-0.05, cutoffFactor=2, dtype=F64),
         dft.GaussKernel2D("a->c", size=[rows, cols], sigmaY=1.5, sigmaX=2.0, amplitude=3.0, cutoffFactor=2,
                           dtype=F64),
         dft.GaussKernel2D("b->c", size=[rows, cols], sigmaY=1.5, sigmaX=2.0, amplitude=-1.5, cutoffFactor=2,
                           dtype=F64),
         dft.SumAllDimensions("sum c", size=[rows, cols], dtype=F64),
         dft.LateralInteractions1D("u->u", size=[1, n], sigmaExc=1.0, amplitudeExc=4.0, sigmaInh=1.0,
                                   amplitudeInh=1.0, amplitudeGlobal=-0.2, cutoffFactor=3, dtype=F64),
         dft.GaussKernel1D("c->u", size=[1, n], sigma=1.0, amplitude=0.3, cutoffFactor=3, dtype=F64),
         dft.GaussKernel1D("row->u", size=[1, n], sigma=1.0, amplitude=-0.7, cutoffFactor=3, dtype=F64)]
    if between:  # between "a->c" and "b->c": the field itself, or a field that "b->c" reads
        moved = e.pop(3) if between == "c" else dft.NeuralField(between, size=[rows, cols], tau=3.0, h=-1.0,
                                                                dtype=F64)
        e.insert([x.label for x in e].index("b->c"), moved)
    inputs = {"a": [("s", "")], "b": [("a", "output")], "c": [("c->c", ""), ("a->c", ""), ("b->c", "")],
              "u": [("u->u", ""), ("c->u", ""), ("row->u", "")], "c->c": [("c", "output")],
              "a->c": [("a", "output")], "b->c": [("b", "output")], "sum c": [("c", "output")],
              "u->u": [("u", "output")], "c->u": [("sum c", "verticalSum")], "row->u": [("u->u", "fullSum")]}
    if between == "w":
        inputs["w"] = [("s", "")]
        inputs["b->c"] = [("w", "output")]
    return dft.Architecture(e, inputs, dt=0.9)


def found(monkeypatch) -> list:
    out = []
    find = fusion.find
    monkeypatch.setattr(fusion, "find", lambda *a, **k: out.append(find(*a, **k)) or out[-1])
    return out



def every(arch):
    return [(e.label, c) for e in arch.elements for c in e.components]


def same(a, b, atol):
    """Every recorded value of two runs within ``atol``."""
    for key in b:
        if key != "run":
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=atol, msg=key)


def run(arch, steps, **kw):
    with torch.no_grad():
        return arch.run(steps, compiled=True, **kw)


@pytest.mark.parametrize("cols", [10, 8])  # rows of whole vectors (8) or not
def test_kernels_of_one_shape_are_applied_once_to_the_sum_of_their_inputs(monkeypatch, cols):
    sums = found(monkeypatch)
    arch = architecture(cols=cols)
    changes = {5: {"a->c.amplitude": 2.0}}
    fast = run(arch, 25, batch=2, changes=changes)
    groups = [set(f.members) for f in sums[0]]
    assert {"c->c", "a->c", "b->c"} in groups and {"u->u", "c->u"} in groups, groups
    with torch.no_grad():
        eager = arch.run(25, batch=2, changes=changes)
        monkeypatch.setattr(native, "FUSE", False)
        alone = arch.run(25, batch=2, changes=changes, compiled=True)
    same(fast, eager, 1e-12)
    same(fast, alone, 1e-13)
    # the state a run ends with holds each kernel's own output, whatever the calls' length
    monkeypatch.setattr(native, "FUSE", True)
    monkeypatch.setattr(native, "CHUNK", 3)
    chunked = run(arch, 25, batch=2, changes=changes)
    for label in ("c->c", "a->c", "b->c", "u->u", "c->u", "row->u"):
        torch.testing.assert_close(chunked["run"].value(arch, label, "output"),
                                   alone["run"].value(arch, label, "output"), rtol=0, atol=1e-13, msg=label)
    more = run(arch, 7, start=chunked["run"])
    with torch.no_grad():
        want = arch.run(7, start=eager["run"])
    same(more, want, 1e-12)


def test_kernels_of_other_widths_in_one_variant_are_applied_one_by_one(monkeypatch):
    sums = found(monkeypatch)
    arch = architecture()
    wide = {"b->c.sigmaY": torch.tensor([1.5, 2.5], dtype=F64)}
    fast = run(arch, 12, batch=2, overrides=wide)
    assert all("b->c" not in f.members for f in sums[0]) and any("a->c" in f.members for f in sums[0])
    with torch.no_grad():
        eager = arch.run(12, batch=2, overrides=wide)
    same(fast, eager, 1e-12)


@pytest.mark.parametrize("between", ["c", "w"])
def test_no_sum_where_an_element_between_the_kernels_could_tell(monkeypatch, between):
    """The field itself between two kernels (it would read one new output and one old), or an
    element between them that writes what the second reads."""
    sums = found(monkeypatch)
    arch = architecture(between)
    fast = run(arch, 12)
    assert all(not {"a->c", "b->c"} <= set(f.members) for f in sums[0]), sums[0]
    with torch.no_grad():
        eager = arch.run(12)
    same(fast, eager, 1e-12)


def test_a_recorded_kernel_is_applied_alone(monkeypatch):
    sums = found(monkeypatch)
    arch = architecture()
    fast = run(arch, 6, record=["c", "a->c"])
    assert all("a->c" not in f.members for f in sums[0]) and any("b->c" in f.members for f in sums[0])
    with torch.no_grad():
        eager = arch.run(6, record=["c", "a->c"])
    torch.testing.assert_close(fast["a->c"], eager["a->c"], rtol=0, atol=1e-12)
    torch.testing.assert_close(fast["c"], eager["c"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_a_nan_or_infinity_in_one_input_of_a_sum_reaches_what_it_reaches_alone(monkeypatch, value):
    """A NaN in one cell of a field (through its sigmoid, a NaN of its output), or an infinite
    input of the kernels, spreads over the steps as far as the C loop's kernels applied one by one
    spread it (the stacked step's dense matrices spread a NaN further: see torchfield.dft.passes)."""
    arch = architecture()
    with torch.no_grad():
        start = arch.run(2, compiled=True)["run"]
        if value != value:
            gi, k = arch.plan().where["a"]
            start.state[gi]["activation"][k, 0, 5, 4] = value
        else:
            arch = architecture()
            arch["s"].amplitude.fill_(value)  # the stimulus of field "a": its output 1 and the rest 0 or NaN
            start = arch.run(1, compiled=True)["run"]
        fast = arch.run(4, start=start, compiled=True)
        monkeypatch.setattr(native, "FUSE", False)
        eager = arch.run(4, start=start, compiled=True)
    assert fast["c"].isnan().any() and not fast["c"].isnan().all()
    for key in eager:
        if key != "run":
            assert torch.equal(fast[key].isnan(), eager[key].isnan()), key
            assert torch.equal(fast[key].isinf(), eager[key].isinf()), key
            finite = fast[key].isfinite()
            torch.testing.assert_close(fast[key][finite], eager[key][finite], rtol=0, atol=1e-12, msg=key)


def fft_pair(rows: int, cols: int, dtype=F64, chained: bool = False) -> dft.Architecture:
    """Two fields, each with an FFT kernel of one spectrum; the second field reads a stimulus.
    ``chained``: the second kernel reads the first kernel's output instead of its field's."""
    e = [dft.GaussStimulus2D("s", size=[rows, cols], sigmaY=1.5, sigmaX=2.5, amplitude=6.0, positionY=2.0,
                             positionX=3.0, dtype=dtype),
         dft.NeuralField("a", size=[rows, cols], tau=5.0, h=-2.0, beta=2.0, dtype=dtype),
         dft.NeuralField("b", size=[rows, cols], tau=4.0, h=-1.0, beta=3.0, dtype=dtype),
         dft.KernelFFT("a->a", size=[rows, cols], sigmaExc=[1.5, 2.0], amplitudeExc=4.0, sigmaInh=[3.0, 4.0],
                       amplitudeInh=2.0, amplitudeGlobal=-0.01, dtype=dtype),
         dft.GaussKernel1D("between", size=[rows, cols], sigma=1.0, amplitude=1.0, dtype=dtype),
         dft.KernelFFT("b->b", size=[rows, cols], sigmaExc=[1.5, 2.0], amplitudeExc=4.0, sigmaInh=[3.0, 4.0],
                       amplitudeInh=2.0, amplitudeGlobal=-0.01, dtype=dtype)]
    inputs = {"a": [("s", ""), ("a->a", "")], "b": [("b->b", ""), ("between", "")], "a->a": [("a", "output")],
              "between": [("a", "output")], "b->b": [("a->a" if chained else "b", "output")]}
    return dft.Architecture(e, inputs)


def pairs_found(monkeypatch) -> list:
    out = []
    pairs = fusion.pairs
    monkeypatch.setattr(fusion, "pairs", lambda *a, **k: out.append(pairs(*a, **k)) or out[-1])
    return out


@pytest.mark.parametrize("size", [(12, 20), (8, 8), (28, 12)])
def test_two_fft_kernels_of_one_spectrum_are_one_complex_transform(monkeypatch, size):
    found_ = pairs_found(monkeypatch)
    arch = fft_pair(*size)
    fast = run(arch, 15, batch=2, record=every(arch))
    assert found_[0] == [("a->a", "b->b")]
    with torch.no_grad():
        eager = arch.run(15, batch=2, record=every(arch))
    same(fast, eager, 1e-12)


def test_fft_kernels_of_other_spectra_or_that_read_each_other_are_applied_one_by_one(monkeypatch):
    found_ = pairs_found(monkeypatch)
    arch = fft_pair(12, 20)
    other = {"b->b.amplitudeInh": torch.tensor([2.0, 2.5], dtype=F64)}  # the second variant's spectra differ
    fast = run(arch, 8, batch=2, overrides=other, record=every(arch))
    chained = fft_pair(12, 20, chained=True)
    fast_chained = run(chained, 8, record=every(chained))
    assert found_ == [[], []]
    with torch.no_grad():
        eager = arch.run(8, batch=2, overrides=other, record=every(arch))
        eager_chained = chained.run(8, record=every(chained))
    for a, b in ((fast, eager), (fast_chained, eager_chained)):
        same(a, b, 1e-12)


def test_two_fft_kernels_of_one_spectrum_in_float32(monkeypatch):
    found_ = pairs_found(monkeypatch)
    arch = fft_pair(16, 24, dtype=torch.float32)
    fast = run(arch, 10, record=every(arch))
    assert found_[0] == [("a->a", "b->b")]
    with torch.no_grad():
        eager = arch.run(10, record=every(arch))
    same(fast, eager, 2e-5)

