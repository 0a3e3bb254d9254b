"""The SMNF's effort gradient through heel strikes against central differences, and its settings."""

import json
import subprocess
import sys

import pytest

from train.walker.controllers import load_tuned
from train.walker.gradients import central_differences, effort_gradient
from train.walker.smnf import SMNFSettings

SOME = ("tau", "rest", "in_exc_width")


def _compare(settings, t_end):
    ad = effort_gradient(settings, t_end=t_end)
    fd = central_differences(settings, t_end=t_end, names=SOME)
    return ad, fd


def test_smooth_field_gradient_matches_central_differences_over_heel_strikes(float64):
    ad, fd = _compare(SMNFSettings(firing_beta=10.0), 2.0)
    assert ad["strikes"] == 2 and not ad["fallen"]
    for name in SOME:
        assert ad["gradient"][name] == pytest.approx(fd[name], rel=1e-6), name


def test_heaviside_surrogate_gradient_points_the_right_way(float64):
    """The surrogate misses the derivative of the threshold crossings: a few percent here."""
    ad, fd = _compare(SMNFSettings(), 2.0)
    assert ad["strikes"] == 2
    for name in SOME:
        a, f = ad["gradient"][name], fd[name]
        assert a * f > 0 and abs(a - f) <= 0.1 * abs(f), (name, a, f)


def test_smooth_firing_is_a_setting_of_its_own(float64):
    from torchfield import Heaviside, Sigmoid
    from train.walker.controllers import walker

    assert isinstance(walker("smnf").hip.law.field.activation, Heaviside)
    field = walker("smnf", settings=SMNFSettings(firing_beta=4.0)).hip.law.field
    assert isinstance(field.activation, Sigmoid) and float(field.activation.beta.detach()) == 4.0


@pytest.mark.parametrize("value, ok", [(None, True), (8.0, True), (0.0, False), (-1.0, False), ("x", False)])
def test_tuned_file_firing_beta(tmp_path, value, ok):
    path = tmp_path / "tuned.json"
    path.write_text(json.dumps({"settings": {**SMNFSettings().to_dict(), "firing_beta": value}}))
    if ok:
        assert load_tuned(path).firing_beta == value
    else:
        with pytest.raises(ValueError, match="firing_beta"):
            load_tuned(path)


def test_gradients_command_refuses_a_bad_firing(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "train.walker", "gradients", "--firing", "soft", "--out",
                           str(tmp_path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("error:") and len(proc.stderr.strip().splitlines()) == 1
    assert "heaviside" in proc.stderr and not any(tmp_path.iterdir())


def test_curves_command_draws_finished_and_interrupted_runs(tmp_path):
    for name, bests in (("a", [-60.0, -55.0]), ("b", [-58.0])):
        folder = tmp_path / name
        folder.mkdir()
        lines = [json.dumps({"generation": i + 1, "best": b, "mean": b, "seconds": 10.0}) for i, b in enumerate(bests)]
        (folder / "log.jsonl").write_text("\n".join(lines) + "\n")
    proc = subprocess.run([sys.executable, "-m", "train.walker", "curves", str(tmp_path / "a"), str(tmp_path / "b"),
                           "--hand-set", "61", "--out", str(tmp_path / "fig")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["a (a)"] == {"generations": 2, "minutes": 0.33, "best_cost": 55.0}
    assert (tmp_path / "fig" / "tuning_curves.png").stat().st_size > 1000


def test_a_long_recorded_walk_of_a_field_fuses_its_steps_and_agrees_with_the_eager_walk(float64, monkeypatch):
    """Under autograd a field's walk runs on the reference simulator; a long one (or any with
    TORCHFIELD_COMPILE=always) fuses each step with torch.compile. Effort and gradient agree."""
    import torch

    from plants import walker as walking
    from train.walker.controllers import walker as make_walker
    from train.walker.gainmap import load_map

    kmap = load_map()[6:9, 6:9]
    v = torch.tensor([[0.2, -0.2]])
    compile_ = torch.compile  # traced and differentiated by AOTAutograd, run by eager kernels: a short compile
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: compile_(fn, backend="aot_eager"))

    def effort_and_gradient(compile_mode: str):
        monkeypatch.setenv("TORCHFIELD_COMPILE", compile_mode)
        w = make_walker("smnf", kmap)
        law = w.hip.law
        record = w.rollout(v, 1.0, dt=0.02)
        (grad,) = torch.autograd.grad(record.effort.sum(), law.input.kernel.a_exc)
        return record.effort, grad, walking.system_of(w)

    long_walk = walking.FUSED_GRAPH_STEPS
    y = torch.zeros(1, 2)
    plain = make_walker("smnf", kmap)
    monkeypatch.setenv("TORCHFIELD_COMPILE", "1")
    with torch.no_grad():
        assert not walking._fuses(plain, y, y, None, long_walk)  # nothing recorded
    assert walking._fuses(plain, y, y, None, long_walk) and not walking._fuses(plain, y, y, None, long_walk - 1)
    assert not walking._fuses(make_walker("sf"), y, y, None, long_walk)  # no field: the chunks are fast
    monkeypatch.setenv("TORCHFIELD_COMPILE", "0")
    assert not walking._fuses(plain, y, y, None, long_walk)
    eager_effort, eager_grad, eager_system = effort_and_gradient("0")
    fused_effort, fused_grad, fused_system = effort_and_gradient("always")
    assert "_compiled_parts" in fused_system.__dict__ and "_compiled_parts" not in eager_system.__dict__
    assert not fused_system.fused  # only for the walk's length
    torch.testing.assert_close(fused_effort, eager_effort, rtol=1e-12, atol=0.0)
    torch.testing.assert_close(fused_grad, eager_grad, rtol=1e-10, atol=0.0)
    assert float(eager_grad) != 0.0


def test_a_fused_step_that_cannot_compile_runs_eagerly_with_a_warning(monkeypatch):
    import torch

    from plants import hybrid

    class System:
        compiled = True

    def fails(*args):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(torch, "compile", lambda fn, **kw: fails)
    system = System()
    step = hybrid._compiled(system, ("advance",), lambda x: x + 1, 0.1)
    with pytest.warns(RuntimeWarning, match="could not be compiled .*no compiler here"):
        assert step(torch.tensor(1.0)) == 2.0
    assert hybrid._compiled(system, ("advance",), None, 0.1)(torch.tensor(2.0)) == 3.0  # eager from now on
