"""The compiled DFT loop as generated C (torchfield.dft.native) against the stacked step:
every element with a C form, batches, changes, chunks, float32, counter noise, and the
fallback to torch.compile where there is no C form or no compiler."""

import ctypes
import subprocess
import sys

import pytest
import torch

from torchfield import dft
from torchfield.dft import counter, native, sigmoidc

F64 = torch.float64


def architecture(dtype=F64) -> dft.Architecture:
    """One of every element class the C loop steps, in an order where some read new values and
    some old; the second field reads the first one's ``h`` and a boost of size (1, 1)."""
    n, e = 20, []
    e += [dft.GaussStimulus1D("s", size=[1, n], sigma=2.0, amplitude=5.0, position=6.0, dtype=dtype),
          dft.BoostStimulus("boost", amplitude=0.7, dtype=dtype),
          dft.NeuralField("u", size=[1, n], tau=4.0, h=-2.0, beta=3.0, dtype=dtype),
          dft.NeuralField("v", size=[1, n], tau=7.0, h=-3.0, beta=1.5, dtype=dtype),
          dft.GaussKernel1D("u->u", size=[1, n], sigma=1.5, amplitude=3.0, cutoffFactor=3, dtype=dtype),
          dft.GaussKernel1D("v->u", size=[1, n], sigma=30.0, amplitude=-1.0, dtype=dtype),  # the whole ring
          dft.MexicanHatKernel1D("u->v", size=[1, n], sigmaExc=1.0, amplitudeExc=2.0, sigmaInh=4.0,
                                 amplitudeInh=1.0, circular=0, cutoffFactor=2, dtype=dtype),
          dft.LateralInteractions1D("v->v", size=[1, n], sigmaExc=2.0, amplitudeExc=1.0, sigmaInh=3.0,
                                    amplitudeInh=0.5, amplitudeGlobal=-0.02, dtype=dtype),
          dft.SumDimension("rows", size=[1, n], sumDimensions=1, amplitude=0.5, dtype=dtype),
          dft.SumDimension("total", size=[1, 1], sumDimensions=[1, 2], amplitude=0.1, dtype=dtype),
          dft.SumDimension("cols", size=[1, 1], sumDimensions=2, amplitude=0.3, dtype=dtype),
          dft.ScaleInput("scaled", size=[1, n], amplitude=-0.4, dtype=dtype),
          dft.PointwiseProduct("product", size=[1, n], dtype=dtype),
          dft.SumInputs("sum", size=[1, n], dtype=dtype),
          dft.MemoryTrace("trace", size=[1, n], tauBuild=5.0, tauDecay=20.0, threshold=0.5, dtype=dtype),
          dft.GaussKernel1D("one tap", size=[1, n], sigma=0.0, amplitude=2.0, dtype=dtype),
          dft.NormalNoise("noise", size=[1, n], amplitude=0.0, dtype=dtype)]
    inputs = {"u": [("s", ""), ("u->u", ""), ("v->u", ""), ("boost", ""), ("cols", ""), ("one tap", "")],
              "v": [("u->v", ""), ("v->v", ""), ("u", "h"), ("scaled", ""), ("trace", ""), ("product", "")],
              "u->u": [("u", "output")], "v->u": [("v", "output")], "u->v": [("u", "output")],
              "v->v": [("v", "output")], "rows": [("u", "output")], "total": [("v", "output")],
              "cols": [("rows", "")], "scaled": [("total", "")], "product": [("u", "output"), ("v", "output")],
              "sum": [("u", "output"), ("boost", ""), ("sum", "")], "trace": [("u", "output")],
              "one tap": [("noise", "")]}
    return dft.Architecture(e, inputs, dt=0.8)


def two_dimensional(circular: int) -> dft.Architecture:
    rows, cols = 9, 13
    return dft.Architecture([
        dft.GaussStimulus2D("s", size=[rows, cols], sigmaY=2.0, sigmaX=3.0, amplitude=6.0, positionY=3.0,
                            positionX=9.0, dtype=F64),
        dft.NeuralField("u", size=[rows, cols], tau=5.0, h=-2.0, beta=2.0, dtype=F64),
        dft.GaussKernel2D("k", size=[rows, cols], sigmaY=1.5, sigmaX=2.5, amplitude=4.0, circularY=circular,
                          circularX=1 - circular, cutoffFactor=2, dtype=F64),
        dft.GaussKernel1D("rows", size=[rows, cols], sigma=1.0, amplitude=-1.0, dtype=F64),
        dft.NormalNoise("noise", size=[rows, cols], amplitude=0.2, dtype=F64),
    ], {"u": [("s", ""), ("k", ""), ("rows", ""), ("noise", "")], "k": [("u", "output")],
        "rows": [("u", "output")]})


def every(arch):
    return [(e.label, c) for e in arch.elements for c in e.components]


def assert_same(a, b, atol):
    for key in a:
        if key != "run":
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=atol, msg=key)


def test_the_c_loop_steps_every_element_as_the_stacked_step_does():
    arch = architecture()
    overrides = {"u.h": torch.tensor([-2.0, -1.0, -2.5], dtype=F64),
                 "u->u.sigma": torch.tensor([1.5, 0.5, 2.5], dtype=F64), "v->v.amplitudeGlobal": 0.01}
    with torch.no_grad():
        fast = arch.run(40, batch=3, overrides=overrides, record=every(arch), compiled=True)
        assert arch.plan().native is True
        eager = arch.run(40, batch=3, overrides=overrides, record=every(arch))
    assert_same(fast, eager, 1e-12)
    trace = eager["trace.activeRegions"]
    assert bool((trace == 1).any()) and bool((trace == 0).any())  # the trace both builds and decays
    assert float(eager["sum.output"].abs().max()) > 1  # the sum reads its own old output


@pytest.mark.parametrize("circular", [0, 1])
def test_the_c_loop_steps_2d_kernels_and_1d_kernels_on_2d_fields(circular):
    arch = two_dimensional(circular)
    quiet = {"noise.amplitude": torch.tensor([0.0, 0.0], dtype=F64)}
    with torch.no_grad():
        fast = arch.run(15, batch=2, overrides=quiet, record=every(arch), compiled=True)
        assert arch.plan().native is True
        eager = arch.run(15, batch=2, overrides=quiet, record=every(arch))
    assert_same(fast, eager, 1e-12)


def test_the_c_loop_keeps_changes_starts_and_chunks():
    arch = architecture()
    changes = {1: {"s.position": 12.0}, 7: {"u->v.amplitudeExc": 5.0}, 13: {"boost.amplitude": -1.0},
               14: {"v.tau": 3.0}}
    with torch.no_grad():
        eager = arch.run(30, batch=2, changes=changes, record=every(arch))
        fast = arch.run(30, batch=2, changes=changes, record=every(arch), compiled=True)
        assert_same(fast, eager, 1e-12)
        more = arch.run(9, start=fast["run"], record=every(arch), compiled=True)
        assert_same(more, arch.run(9, start=eager["run"], record=every(arch)), 1e-12)
        assert torch.equal(arch.run(30, batch=2, changes=changes, record=every(arch), compiled=True)["u.activation"],
                           fast["u.activation"])
        chunks = native.CHUNK
        native.CHUNK = 4  # a run of 30 steps in 8 calls: the recorded steps continue across them
        try:
            chunked = arch.run(30, batch=2, changes=changes, record=every(arch), compiled=True)
        finally:
            native.CHUNK = chunks
    assert_same(chunked, fast, 0.0)


def test_a_run_that_continues_another_uses_its_program_again(monkeypatch):
    """The program is made again only where a run's prepared kernels or stimuli, batch,
    record or layout differ; used again, it gives what a newly made one gives."""
    made = []
    program = native.Program
    monkeypatch.setattr(native, "Program", lambda *a, **k: made.append(1) or program(*a, **k))
    arch = architecture()
    with torch.no_grad():
        first = arch.run(6, batch=2, record=every(arch), compiled=True)
        assert len(made) == 1
        second = arch.run(5, start=first["run"], record=every(arch), compiled=True)
        third = arch.run(4, start=second["run"], record=every(arch), compiled=True)
        assert len(made) == 1  # the same kernels, stimuli, batch and record: made once
        whole = arch.run(15, batch=2, record=every(arch), compiled=True)  # kernels prepared anew: made again
        assert len(made) == 2
        for key in whole:
            if key != "run":
                torch.testing.assert_close(torch.cat([first[key], second[key], third[key]]), whole[key], rtol=0,
                                           atol=0, msg=key)
        # a change of a kernel, a stimulus, a record or a batch is a program of its own
        changed = arch.run(5, start=first["run"], changes={1: {"u->u.amplitude": 9.0}, 3: {"s.position": 2.0}},
                           record=every(arch), compiled=True)
        assert len(made) == 4
        assert_same(changed, arch.run(5, start=first["run"], changes={1: {"u->u.amplitude": 9.0},
                                                                      3: {"s.position": 2.0}}, record=every(arch)),
                    1e-12)
        few = arch.run(5, start=first["run"], record=["u"], compiled=True)
        assert len(made) == 5
        torch.testing.assert_close(few["u"], second["u.activation"], rtol=0, atol=0)
        one = arch.run(3, record=every(arch), compiled=True)
        assert len(made) == 6
        assert_same(one, arch.run(3, record=every(arch)), 1e-12)


def test_the_c_loop_draws_the_counter_noise_on_2d_fields():
    """With noise on, the noise of a 2D field in the C loop is amplitude / sqrt(dt) times
    counter.normal of the run's key at each step (glibc's vector log, cos and sin agree with
    torch's to a few ulp); the 1D case against the torch.compile loop is in test_dft.py."""
    arch = two_dimensional(1)
    seeded = lambda: torch.Generator().manual_seed(5)  # noqa: E731
    with torch.no_grad():
        fast = arch.run(12, batch=2, record=[("noise", "output")], compiled=True, generator=seeded())
    assert arch.plan().native is True
    keys = counter.row_keys(counter.run_key(seeded()), torch.tensor([arch.index["noise"]]), 2)
    expected = 0.2 * torch.stack([counter.normal(keys, t, (9, 13), F64) for t in range(1, 13)])
    torch.testing.assert_close(fast["noise.output"], expected, rtol=0, atol=1e-14)


def tiny(dtype=F64) -> dft.Architecture:
    """A stimulus and a field: what the fallback tests compile with torch.compile (quickly)."""
    return dft.Architecture([dft.GaussStimulus1D("s", size=[1, 8], sigma=1.0, amplitude=3.0, position=4.0, dtype=dtype),
                             dft.NeuralField("u", size=[1, 8], tau=4.0, h=-2.0, dtype=dtype)], {"u": [("s", "")]})


def test_the_c_loop_in_float32():
    arch = architecture(torch.float32)
    with torch.no_grad():
        fast = arch.run(20, record=every(arch), compiled=True)
        assert arch.plan().native is True
        eager = arch.run(20, record=every(arch))
    assert_same(fast, eager, 2e-5)


def test_an_element_the_c_loop_cannot_step_is_compiled_by_torch_compile():
    """A whole-field kernel reading a (1, 1) input (broadcast by the stacked step) has no C
    form, and it cannot be scanned: each step is one torch.compile program."""
    arch = dft.Architecture([
        dft.BoostStimulus("b", amplitude=0.5, dtype=F64),
        dft.NeuralField("u", size=[1, 8], tau=5.0, h=-1.0, dtype=F64),
        dft.KernelFFT("k", size=[1, 8], sigmaExc=1.5, amplitudeExc=2.0, dtype=F64),
    ], {"u": [("b", ""), ("k", "")], "k": [("b", "")]})
    with torch.no_grad():
        fast = arch.run(5, record=["u", "k"], compiled=True)
        eager = arch.run(5, record=["u", "k"])
    assert arch.plan().native is False
    assert_same(fast, eager, 1e-12)


def test_without_a_c_compiler_the_loop_is_torch_compile(monkeypatch, tmp_path):
    arch = tiny()
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("TORCHFIELD_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(native, "_LIBRARIES", {})
    with torch.no_grad():
        fast = arch.run(4, record=["u"], compiled=True)
        eager = arch.run(4, record=["u"])
    assert arch.plan().native is False
    assert_same(fast, eager, 1e-12)


def _in_a_new_process(cache) -> list[str]:
    """``[native, compiler calls]`` of a compiled run of :func:`architecture` in a fresh process."""
    code = ("import torch, sys; sys.path.insert(0, 'tests'); from test_dft_native import architecture; "
            "from torchfield.dft import native; calls = []; run = native.subprocess.run; "
            "native.subprocess.run = lambda *a, **k: calls.append(1) or run(*a, **k); "
            "arch = architecture(); torch.set_grad_enabled(False); arch.run(3, compiled=True); "
            "print(arch.plan().native, len(calls))")
    env = {"TORCHFIELD_CACHE": str(cache), "PATH": "/usr/bin:/bin", "PYTHONPATH": "."}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.split()


def test_a_compiled_loop_is_kept_in_the_cache_for_the_next_process(tmp_path):
    """A second process finds the library the first compiled (it does not compile again); a
    library that cannot be loaded (left truncated) is built again."""
    first = _in_a_new_process(tmp_path)
    assert first[0] == "True" and int(first[1]) >= 1
    assert _in_a_new_process(tmp_path) == ["True", "0"]
    (library,) = (tmp_path / "dft").glob("loop_*.so")
    assert not [p for p in (tmp_path / "dft").iterdir() if p.is_dir()]  # no half-built library left
    library.write_bytes(b"not a library")
    third = _in_a_new_process(tmp_path)
    assert third[0] == "True" and int(third[1]) >= 1 and library.read_bytes()[:4] == b"\x7fELF"


def test_an_unwritable_cache_folder_is_passed_over(monkeypatch, tmp_path):
    arch = architecture()
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("TORCHFIELD_CACHE", str(tmp_path / "file" / "cache"))  # a folder that cannot exist
    monkeypatch.setattr(native, "_LIBRARIES", {})
    with torch.no_grad():
        fast = arch.run(5, record=["u"], compiled=True)["u"]
        assert arch.plan().native is True
        torch.testing.assert_close(fast, arch.run(5, record=["u"])["u"], rtol=0, atol=1e-12)


def test_what_the_c_loop_cannot_read_safely_is_left_to_torch_compile(monkeypatch, tmp_path):
    """A parameter of another dtype than the run's, an input of the right cells but another
    shape, and a compiler that fails (tried once, not on every run) all fall back."""
    arch = tiny()
    arch.elements[1].tau.data = arch.elements[1].tau.data.float()  # `u`'s tau in float32
    with torch.no_grad():
        fast = arch.run(4, record=["u"], compiled=True)["u"]
        assert arch.plan().native is False
        torch.testing.assert_close(fast, arch.run(4, record=["u"])["u"], rtol=0, atol=1e-6)
    shaped = dft.Architecture([dft.NeuralField("a", size=[2, 3], dtype=F64),
                               dft.NeuralField("b", size=[1, 6], dtype=F64)], {"b": [("a", "output")]})
    with torch.no_grad(), pytest.raises(ValueError, match="cannot take an input of size"):
        shaped.run(2)
    with torch.no_grad(), pytest.raises(RuntimeError, match="expand"):  # torch.compile's tracing refuses it
        shaped.run(2, compiled=True)
    assert shaped.plan().native is False
    failing = tmp_path / "cc"
    failing.write_text("#!/bin/sh\necho built >> \"$(dirname \"$0\")/calls\"\nexit 1\n")
    failing.chmod(0o755)
    monkeypatch.setenv("CC", f"{failing} -O0")  # a compiler named with an argument
    monkeypatch.setenv("TORCHFIELD_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(native, "_LIBRARIES", {})
    other = tiny()
    other.elements[1].h.data.fill_(-1.0)  # another source than the runs above
    with torch.no_grad():
        for _ in range(3):
            other.run(2, compiled=True)
            assert other.plan().native is False
    assert (tmp_path / "calls").read_text().count("built") == 3  # three sets of flags, once


def test_a_library_cut_short_in_the_cache_is_built_again(tmp_path):
    first = _in_a_new_process(tmp_path)
    assert first[0] == "True"
    (library,) = (tmp_path / "dft").glob("loop_*.so")
    library.write_bytes(library.read_bytes()[:4096])  # a copy cut short: the loader would crash on it
    again = _in_a_new_process(tmp_path)
    assert again[0] == "True" and int(again[1]) >= 1


def test_a_chunk_is_bounded_by_the_kernels_taps_as_well_as_the_cells(monkeypatch):
    """A field of 4,000 cells whose kernel reaches the whole ring sums 16 million taps a step:
    bounded at 8 million a call, each step is a call of its own (so that Ctrl-C stops a long
    run between calls)."""
    monkeypatch.setattr(native, "CELL_STEPS", 2**23)
    n = 4000
    arch = dft.Architecture([dft.NeuralField("u", size=[1, n], dtype=F64),
                             dft.GaussKernel1D("u->u", size=[1, n], sigma=1e4, amplitude=1.0, dtype=F64)],
                            {"u": [("u->u", "")], "u->u": [("u", "output")]})
    calls = []
    compile_ = native._compile

    def counted(source):
        function = compile_(source)
        return lambda *args: calls.append(args[2]) or function(*args)

    monkeypatch.setattr(native, "_compile", counted)
    with torch.no_grad():
        fast = arch.run(3, record=["u"], compiled=True)["u"]
    assert arch.plan().native is True and calls == [1, 1, 1]
    with torch.no_grad():
        torch.testing.assert_close(fast, arch.run(3, record=["u"])["u"], rtol=0, atol=1e-12)


def test_the_cache_forgets_libraries_no_run_has_loaded_for_a_month(monkeypatch, tmp_path):
    import os
    import time

    monkeypatch.setenv("TORCHFIELD_CACHE", str(tmp_path))
    monkeypatch.setattr(native, "_LIBRARIES", {})
    folder = tmp_path / "dft"
    folder.mkdir()
    stale, recent = folder / "loop_stale.so", folder / "loop_recent.so"
    for path, days in ((stale, 40), (recent, 5)):
        path.write_bytes(b"\x7fELF")
        os.utime(path, (time.time() - days * 86400,) * 2)
    arch = tiny()
    arch.elements[1].h.data.fill_(-2.5)  # a source no other test builds
    with torch.no_grad():
        arch.run(2, compiled=True)
    assert arch.plan().native is True
    assert not stale.exists() and recent.exists() and len(list(folder.glob("loop_*.so"))) == 2


def fft_architecture(rows: int, cols: int, dtype=F64) -> dft.Architecture:
    """A field with a whole-field kernel of its own, a stimulus and a boost."""
    two = rows > 1 and cols > 1
    return dft.Architecture([
        dft.GaussStimulus2D("s", size=[rows, cols], sigmaY=1.5, sigmaX=2.0, amplitude=5.0, positionY=2.0,
                            positionX=3.0, dtype=dtype),
        dft.BoostStimulus("boost", amplitude=0.3, dtype=dtype),
        dft.NeuralField("u", size=[rows, cols], tau=5.0, h=-2.0, beta=2.0, dtype=dtype),
        dft.KernelFFT("k", size=[rows, cols], sigmaExc=[1.5, 2.5] if two else 2.0, amplitudeExc=6.0,
                      sigmaInh=[3.0, 4.0] if two else 4.0, amplitudeInh=2.5, amplitudeGlobal=-0.01, dtype=dtype),
    ], {"u": [("s", ""), ("boost", ""), ("k", "")], "k": [("u", "output")]})


@pytest.mark.parametrize("size", [(100, 100), (9, 13), (8, 12), (6, 6), (1, 20), (7, 1), (14, 11)],
                         ids=lambda s: f"{s[0]}x{s[1]}")
def test_the_c_loop_applies_the_fft_kernel_as_torch_fft_does(size):
    """Lengths whose factors are 4, 2, 3, 5 and other primes (7, 11, 13), odd and even, 1D and
    2D; every variant of a batch with its own amplitude and widths."""
    arch = fft_architecture(*size)
    two = size[0] > 1 and size[1] > 1
    overrides = {"k.amplitudeExc": torch.tensor([6.0, 3.0, 9.0], dtype=F64),
                 "k.sigmaInh": (torch.tensor([[3.0, 4.0], [2.0, 5.0], [4.0, 1.0]], dtype=F64) if two
                                else torch.tensor([4.0, 2.0, 6.0], dtype=F64))}
    with torch.no_grad():
        fast = arch.run(12, batch=3, overrides=overrides, record=every(arch), compiled=True)
        assert arch.plan().native is True
        eager = arch.run(12, batch=3, overrides=overrides, record=every(arch))
    assert_same(fast, eager, 1e-12)
    assert float(eager["k.output"].abs().max()) > 0.1


def test_the_c_loop_applies_the_fft_kernel_in_float32():
    arch = fft_architecture(10, 12, torch.float32)
    with torch.no_grad():
        fast = arch.run(10, record=every(arch), compiled=True)
        assert arch.plan().native is True
        eager = arch.run(10, record=every(arch))
    assert_same(fast, eager, 2e-5)


def shapes_architecture(circular: int) -> dft.Architecture:
    """The 2D elements: lateral interactions with and without inhibition, the three sums, a
    transpose of a 2D field and of a row, expansions along each dimension, and rows and columns
    broadcast into a field, a scaling and a sum."""
    rows, cols = 7, 10
    e = [dft.GaussStimulus2D("s", size=[rows, cols], sigmaY=1.5, sigmaX=2.0, amplitude=6.0, positionY=3.0,
                             positionX=7.0, dtype=F64),
         dft.GaussStimulus1D("row stimulus", size=[1, cols], sigma=2.0, amplitude=1.5, position=3.0, dtype=F64),
         dft.NeuralField("u", size=[rows, cols], tau=5.0, h=-2.0, beta=2.0, dtype=F64),
         dft.NeuralField("v", size=[cols, rows], tau=4.0, h=-1.0, beta=3.0, dtype=F64),
         dft.NeuralField("line", size=[1, cols], tau=3.0, h=-1.5, dtype=F64),
         dft.LateralInteractions2D("u -> u", size=[rows, cols], sigmaExcY=1.5, sigmaExcX=2.0, amplitudeExc=4.0,
                                   sigmaInhY=2.5, sigmaInhX=3.0, amplitudeInh=1.5, amplitudeGlobal=-0.05,
                                   circularY=circular, circularX=1 - circular, cutoffFactor=2, dtype=F64),
         dft.LateralInteractions2D("v -> v", size=[cols, rows], sigmaExcY=1.0, sigmaExcX=1.0, amplitudeExc=2.0,
                                   amplitudeInh=0.0, amplitudeGlobal=0.02, dtype=F64),
         dft.SumAllDimensions("sums", size=[rows, cols], dtype=F64),
         dft.Transpose("u transposed", size=[cols, rows], dtype=F64),
         dft.Transpose("line down", size=[cols, 1], dtype=F64),
         dft.ExpandDimension2D("rows of line", size=[rows, cols], expandDimension=1, dtype=F64),
         dft.ExpandDimension2D("columns of sums", size=[rows, cols], expandDimension=2, dtype=F64),
         dft.ScaleInput("scaled row", size=[rows, cols], amplitude=0.7, dtype=F64),
         dft.SumInputs("sum", size=[cols, rows], dtype=F64)]
    inputs = {"u": [("s", ""), ("u -> u", ""), ("rows of line", ""), ("columns of sums", ""), ("scaled row", "")],
              "v": [("v -> v", ""), ("u transposed", ""), ("line down", "")],
              "line": [("row stimulus", ""), ("sums", "verticalSum")],
              "u -> u": [("u", "output")], "v -> v": [("v", "output")], "sums": [("u", "output")],
              "u transposed": [("u", "output")], "line down": [("line", "output")],
              "rows of line": [("line", "output")], "columns of sums": [("sums", "horizontalSum")],
              "scaled row": [("row stimulus", "")],
              "sum": [("v", "output"), ("line down", ""), ("sums", "horizontalSum"), ("sums", "fullSum")]}
    return dft.Architecture(e, inputs, dt=0.9)


@pytest.mark.parametrize("circular", [0, 1])
def test_the_c_loop_steps_the_2d_elements_and_broadcast_inputs(circular):
    arch = shapes_architecture(circular)
    overrides = {"u -> u.amplitudeInh": torch.tensor([1.5, 0.0], dtype=F64),
                 "s.positionX": torch.tensor([7.0, 2.0], dtype=F64)}
    with torch.no_grad():
        fast = arch.run(15, batch=2, overrides=overrides, record=every(arch), compiled=True)
        assert arch.plan().native is True
        eager = arch.run(15, batch=2, overrides=overrides, record=every(arch))
    assert_same(fast, eager, 1e-12)
    assert float(eager["sum.output"].abs().max()) > 1  # the sum reads a row, a column and a cell


def test_the_c_loop_adds_a_fields_stimuli_again_after_each_change():
    """A field's stimuli are added up once a run: a change of one stimulus, or a stimulus that
    is 0 at first, is followed."""
    arch = shapes_architecture(1)
    changes = {1: {"s.amplitude": 0.0}, 5: {"s.amplitude": 6.0}, 9: {"row stimulus.position": 8.0}}
    with torch.no_grad():
        fast = arch.run(14, changes=changes, record=every(arch), compiled=True)
        eager = arch.run(14, changes=changes, record=every(arch))
    assert_same(fast, eager, 1e-12)
    assert float(eager["u.activation"][3].max()) < float(eager["u.activation"][8].max())


@pytest.mark.parametrize("inhibition", [0.0, 1.5])
def test_elements_that_read_their_own_output_read_its_old_values(inhibition):
    """Lateral interactions and a square transpose of their own outputs, from a start where the
    outputs are not 0: the C forms read the old values, as the stacked step does."""
    arch = dft.Architecture([
        dft.LateralInteractions2D("k", size=[6, 8], sigmaExcY=1.0, sigmaExcX=1.5, amplitudeExc=0.9, sigmaInhY=2.0,
                                  sigmaInhX=2.0, amplitudeInh=inhibition, amplitudeGlobal=-0.01, dtype=F64),
        dft.Transpose("t", size=[5, 5], dtype=F64),
    ], {"k": [("k", "output")], "t": [("t", "output")]})
    with torch.no_grad():
        start = arch.run(0)["run"]
        for label in ("k", "t"):
            gi, _ = arch.plan().where[label]
            state = start.state[gi]["output"]
            state.copy_(torch.rand(state.shape, generator=torch.Generator().manual_seed(gi), dtype=F64))
        fast = arch.run(4, record=every(arch), start=start, compiled=True)
        assert arch.plan().native is True
        eager = arch.run(4, record=every(arch), start=start)
    assert_same(fast, eager, 1e-12)
    assert float(eager["k.output"].abs().max()) > 0.1
    assert not torch.equal(eager["t.output"][0], eager["t.output"][1])  # transposed back and forth


@pytest.mark.parametrize("amplitude, sigma", [(1.0, 0.0), (0.0, 1.0)], ids=["one tap", "amplitude 0"])
def test_a_nan_or_infinity_reaches_the_cells_of_a_2d_kernel_it_reaches_in_the_stacked_step(amplitude, sigma):
    """A kernel of width 0 and a kernel of amplitude 0 read each cell alone: a NaN (0 times an
    infinity) and an infinity stay where they are, and are not made 0."""
    arch = dft.Architecture([
        dft.GaussStimulus2D("s", size=[4, 4], sigmaY=0.1, sigmaX=0.1, amplitude=1e308, positionY=4.0, positionX=1.0,
                            circularY=0, circularX=0, dtype=F64),
        dft.ScaleInput("inf", size=[4, 4], amplitude=10.0, dtype=F64),  # an infinity at (3, 0)
        dft.ScaleInput("nan", size=[4, 4], amplitude=0.0, dtype=F64),  # a NaN there, 0 elsewhere
        dft.GaussKernel2D("of nan", size=[4, 4], sigmaY=sigma, sigmaX=sigma, amplitude=amplitude, circularY=0,
                          circularX=0, dtype=F64),
        dft.GaussKernel2D("of inf", size=[4, 4], sigmaY=sigma, sigmaX=sigma, amplitude=amplitude, circularY=0,
                          circularX=0, dtype=F64),
    ], {"inf": [("s", "")], "nan": [("inf", "")], "of nan": [("nan", "")], "of inf": [("inf", "")]})
    with torch.no_grad():
        fast = arch.run(1, record=["of nan", "of inf"], compiled=True)
        assert arch.plan().native is True
        eager = arch.run(1, record=["of nan", "of inf"])
    for key in ("of nan", "of inf"):
        assert torch.equal(torch.isnan(fast[key]), torch.isnan(eager[key])), key
        assert torch.equal(torch.isinf(fast[key]), torch.isinf(eager[key])), key
        finite = [torch.nan_to_num(r[key], 0.0, 0.0, 0.0) for r in (fast, eager)]
        torch.testing.assert_close(finite[0], finite[1], rtol=1e-12, atol=0)
    assert bool(torch.isnan(eager["of nan"]).any())


@pytest.mark.parametrize("element", ["sums", "lateral"])
def test_sums_that_read_their_own_sums_read_the_old_ones(element):
    size = [3, 5]
    made = (dft.SumAllDimensions("k", size=size, dtype=F64) if element == "sums" else
            dft.LateralInteractions2D("k", size=size, sigmaExcY=1.0, sigmaExcX=1.0, amplitudeExc=1.0, dtype=F64))
    arch = dft.Architecture([made], {"k": [("k", "verticalSum")]})
    with torch.no_grad():
        start = arch.run(0)["run"]
        gi, _ = arch.plan().where["k"]
        start.state[gi]["verticalSum"].copy_(torch.arange(1.0, 6.0, dtype=F64).reshape(1, 1, 1, 5))
        fast = arch.run(2, record=every(arch), start=start, compiled=True)
        assert arch.plan().native is True
        eager = arch.run(2, record=every(arch), start=start)
    assert_same(fast, eager, 1e-12)
    assert float(eager["k.verticalSum"][0].abs().max()) == 15.0


def _sigmoid_in_c(z: torch.Tensor) -> torch.Tensor:
    """``1 / (1 + exp(z))`` by ``tf_sigmoid`` (the loop's own sigmoid, of ``u = z`` at ``beta = -1``),
    through a library of its own."""
    real = native.REAL[z.dtype]
    functions = dict(zip(("exp", "log", "sqrt", "cos", "sin"), native.MATH[real]))
    header = native._HEADER.format(real=real, upper=real.upper(), vectors=native.VECTORS, threefry="", **functions)
    source = (header + sigmoidc.HELPERS + "int run(void **P, const int64_t *steps, int64_t count) {\n"
              "  (void)steps; tf_sigmoid((real *)P[0], (const real *)P[1], (real)-1, count); return 0;\n}\n")
    out = torch.empty_like(z)
    function = native._compile(source)
    function((ctypes.c_void_p * 2)(out.data_ptr(), z.data_ptr()), None, out.numel())
    return out


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_loops_sigmoid_is_the_sigmoid_to_its_last_bits(dtype):
    """1 / (1 + exp(z)) over the range where it is neither 0 nor 1, past both ends, and at
    NaN and the infinities; odd lengths exercise the last partial vector."""
    top = 700.0 if dtype == torch.float64 else 85.0
    z = torch.cat([torch.linspace(-top, top, 20_001, dtype=torch.float64),
                   torch.rand(997, dtype=torch.float64) * 80 - 40])
    exact = torch.sigmoid(-z)  # float64: the reference for both
    got = _sigmoid_in_c(z.to(dtype)).double()
    eps = torch.finfo(dtype).eps
    # relative to the value, within a few ulp of the rounded argument's exact sigmoid
    rounded = torch.sigmoid(-z.to(dtype).double())
    assert ((got - rounded).abs() <= 4 * eps * rounded).all()
    assert (got - exact).abs().max() <= 8 * eps
    ends = torch.tensor([-1e4, -760.0, -100.0, 100.0, 720.0, 1e4, float("inf"), float("-inf"), float("nan")],
                        dtype=dtype)
    got = _sigmoid_in_c(ends)
    want = torch.sigmoid(-ends)
    assert torch.equal(got[[0, 1, 2, 6, 7]], want[[0, 1, 2, 6, 7]])  # exactly 1, or exactly 0 at z = inf
    assert (got[3] - want[3]).abs() <= 4 * eps * want[3]  # z = 100: a small normal number, to its last bits
    assert (got[[4, 5]] <= torch.finfo(dtype).tiny).all()  # below the smallest normal number: 0 or about it
    assert got[8].isnan()


def test_a_fields_input_sum_is_in_the_state_a_run_ends_with_where_nothing_reads_it(monkeypatch):
    """Unread and unrecorded, a field's input sum is written on each call's last step only; the
    state after every call holds the sum of that step, as the stacked step's does."""
    arch = architecture()
    monkeypatch.setattr(native, "CHUNK", 4)
    with torch.no_grad():
        fast = arch.run(10, batch=2, record=["u"], compiled=True)
        eager = arch.run(10, batch=2, record=["u"])
    for label in ("u", "v"):
        torch.testing.assert_close(fast["run"].value(arch, label, "inputSum"),
                                   eager["run"].value(arch, label, "inputSum"), rtol=0, atol=1e-12)
    torch.testing.assert_close(fast["u"], eager["u"], rtol=0, atol=1e-12)
