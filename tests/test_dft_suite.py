"""The public cross-framework validation suite (100 1D and 100 2D simulations) against its
float64 references, read from ../shared/reference/dft/suite: ``init()``, 500 steps with the
stimuli on, every stimulus amplitude set to 0, 500 steps more. Simulations that differ only
in their parameters run as one batch of variants."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from torchfield import dft

SUITE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "dft" / "suite"
TOL = 1e-4  # the suite's own bound for float64 frameworks
pytestmark = pytest.mark.skipif(not (SUITE / "cosivina_presets.json").exists(),
                                reason="the DFT reference data is not in ../shared")


def structure(arch: dft.Architecture) -> str:
    """The architecture with its continuous parameters left out: what a batch of variants shares."""
    data = dft.to_dict(arch)["simulator"]
    for element, e in zip(data["elements"], arch.elements):
        element["param"] = {k: v for k, v in element["param"].items() if k not in e.numbers}
    return json.dumps(data, sort_keys=True)


def batches(dim: str) -> list[tuple[list[int], dft.Architecture, dict[str, torch.Tensor]]]:
    presets = json.loads((SUITE / "cosivina_presets.json").read_text())
    ids = np.load(SUITE / f"ref_{dim}.npz")["ids"]
    groups: dict[str, list[tuple[int, dft.Architecture]]] = {}
    for i, sid in enumerate(ids):
        arch = dft.load(presets[f"{dim}/{sid}"], dtype=torch.float64)
        groups.setdefault(structure(arch), []).append((i, arch))
    out = []
    for members in groups.values():
        first = members[0][1]
        overrides = {f"{e.label}.{name}": torch.stack([getattr(a[e.label], name).detach() for _, a in members])
                     for e in first.elements for name in e.numbers}
        out.append(([i for i, _ in members], first, overrides))
    return out


@pytest.mark.parametrize("dim", ["1d", "2d"])
def test_the_suite_within_its_tolerance_and_agreeing_on_every_bump(dim):
    ref = np.load(SUITE / f"ref_{dim}.npz")
    worst, checked, bumps = 0.0, 0, 0
    for rows, arch, overrides in batches(dim):
        stimuli = [e.label for e in arch.elements if isinstance(e, (dft.GaussStimulus1D, dft.GaussStimulus2D))]
        off = {f"{label}.amplitude": torch.zeros(len(rows), dtype=torch.float64) for label in stimuli}
        with torch.no_grad():
            u = arch.run(1000, record=["field u"], batch=len(rows), overrides=overrides, changes={501: off})["field u"]
        for b, i in enumerate(rows):
            for phase, step in enumerate((500, 1000)):
                expected = ref["final"][i, phase]
                got = u[step - 1, b].numpy().reshape(expected.shape)
                worst = max(worst, float(np.abs(got - expected).max()))
                bumps += bool(got.max() > 0) == bool(expected.max() > 0)
                checked += 1
    assert checked == 200 and bumps == 200
    assert worst < 1e-12 < TOL  # measured: 7.1e-15 (1D) and 3.6e-14 (2D)
