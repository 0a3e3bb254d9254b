"""cosivina's presets in torchfield.dft against cosivina_python's float64 trajectories (noise off),
read from ../shared/reference/dft/presets."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from torchfield import dft

PRESETS = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dft"
MANIFEST = PRESETS / "presets" / "manifest.json"
VARIANTS = json.loads(MANIFEST.read_text())["variants"] if MANIFEST.exists() else []
TOL = 1e-8
pytestmark = pytest.mark.skipif(not VARIANTS, reason="the DFT reference data is not in ../shared")


def reproduce(variant: dict, last: int) -> float:
    """The largest difference to the reference at its recorded steps up to ``last``."""
    root = PRESETS / "presets"
    arch = dft.load(root / variant["json"], dtype=torch.float64)
    ref = np.load(root / variant["reference"])
    steps = [int(s) for s in ref["steps"] if s <= last]
    labels = [f["label"] for f in variant["fields"]]
    with torch.no_grad():
        out = arch.run(max(steps), record=labels)
    return max(float(np.abs(out[label][s - 1].numpy() - ref[f"field::{label}"][i]).max())
               for label in labels for i, s in enumerate(steps))


@pytest.mark.parametrize("variant", VARIANTS, ids=[v["id"] for v in VARIANTS])
def test_every_variant_follows_cosivina_python(variant):
    """Every field at every recorded step (1, T/5, ..., T), float64."""
    assert reproduce(variant, variant["steps"]) <= TOL


@pytest.mark.parametrize("variant", [v for v in VARIANTS if v.get("json_source_encoding")],
                         ids=lambda v: v["id"])
def test_jsonlab_empty_inputs_read_as_none(variant):
    root = PRESETS / "presets"
    plain, source = dft.load(root / variant["json"]), dft.load(root / variant["json_source_encoding"])
    assert plain.inputs == source.inputs and dft.to_dict(plain) == dft.to_dict(source)


@pytest.mark.parametrize("name", ["presetLookingModel_old", "presetLookingModel_young"])
def test_the_looking_models_load_and_run(name):
    """cosivina_python has no MemoryTrace, so no reference: the traces must follow their own rule."""
    arch = dft.load(PRESETS / "cosivina-presets" / f"{name}.json", dtype=torch.float64)
    traces = [e.label for e in arch.elements if isinstance(e, dft.MemoryTrace)]
    assert len(traces) == 2
    with torch.no_grad():
        out = arch.run(20, record=[*arch.fields(), *traces], generator=torch.Generator().manual_seed(0))
    assert all(bool(torch.isfinite(v).all()) for k, v in out.items() if k != "run")


@pytest.mark.parametrize("name", ["presetDCCS_young__stimA", "presetSceneRepresentation__stimA",
                                  "presetThreeLayerField_changeDetection__stimB", "presetCouplingFFT__stimB"])
def test_the_stacked_step_equals_the_element_by_element_step(name):
    variant = next(v for v in VARIANTS if v["id"] == name)
    arch = dft.load(PRESETS / "presets" / variant["json"], dtype=torch.float64)
    labels = [f["label"] for f in variant["fields"]]
    with torch.no_grad():
        stacked = arch.run(60, record=labels)
        one_by_one = arch.run(60, record=labels, stacked=False)
    assert len(arch.plan().groups) < len(arch.elements)
    for label in labels:
        torch.testing.assert_close(stacked[label], one_by_one[label], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["presetThreeLayerField_changeDetection__stimB", "presetCouplingFFT__stimB",
                                  "presetSceneRepresentation__stimA", "presetSceneRepresentationFFT__stimA"])
def test_the_compiled_run_follows_cosivina_python(name):
    """A compiled run (the generated C loop, its FFT kernels by its own FFT) against the
    reference at every recorded step of the first 100."""
    variant = next(v for v in VARIANTS if v["id"] == name)
    root = PRESETS / "presets"
    arch = dft.load(root / variant["json"], dtype=torch.float64)
    ref = np.load(root / variant["reference"])
    labels = [f["label"] for f in variant["fields"]]
    steps = [int(s) for s in ref["steps"] if s <= 100]
    with torch.no_grad():
        out = arch.run(max(steps), record=labels, compiled=True)
    assert arch.plan().native is True
    worst = max(float(np.abs(out[label][s - 1].numpy() - ref[f"field::{label}"][i]).max())
                for label in labels for i, s in enumerate(steps))
    assert worst <= TOL


def test_the_command_writes_the_fields_the_architecture_computes(tmp_path, capsys):
    from torchfield.dft.__main__ import main

    variant = next(v for v in VARIANTS if v["id"] == "presetTwoLayerField_selection__stimB")
    path = PRESETS / "presets" / variant["json"]
    summary = main(["run", str(path), "--steps", "150", "--out", str(tmp_path / "r"), "--no-progress"])
    saved = np.load(tmp_path / "r" / "fields.npz")
    with torch.no_grad():
        direct = dft.load(path, dtype=torch.float64).run(150)
    for label in ("field u", "field v"):
        np.testing.assert_array_equal(saved[f"field::{label}"], direct[label].numpy())
        assert (tmp_path / "r" / f"{label.replace(' ', '_')}.png").stat().st_size > 0
    assert json.loads((tmp_path / "r" / "run.json").read_text())["fields"] == summary["fields"]
    assert dft.to_dict(dft.load(tmp_path / "r" / "architecture.json")) == dft.to_dict(dft.load(path))
    compiled = main(["run", str(path), "--steps", "150", "--out", str(tmp_path / "c"), "--no-progress", "--compile"])
    assert compiled["compiled"] and not summary["compiled"]
    fast = np.load(tmp_path / "c" / "fields.npz")
    for label in ("field u", "field v"):  # run in chunks, the compiled program serves each
        np.testing.assert_allclose(fast[f"field::{label}"], saved[f"field::{label}"], rtol=0, atol=1e-12)
    for out, argv, message in [("r", ["--steps", "5"], "already holds files"),
                               ("new", ["--record", "field w"], "'field w'"),
                               ("new", ["--steps", "0"], "--steps: must be at least 1")]:
        with pytest.raises(SystemExit) as stop:
            main(["run", str(path), "--out", str(tmp_path / out), *argv])
        err = capsys.readouterr().err.strip()
        assert stop.value.code == 2 and err.startswith("error:") and "\n" not in err and message in err
