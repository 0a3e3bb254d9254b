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
