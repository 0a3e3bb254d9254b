"""A population's rollouts run as one compiled stack give the fitness of the vmapped and per-individual paths."""

import json
import math
import os
import subprocess
import sys

import pytest
import torch
from conftest import LinearFeedback
from test_train import cartpole_problem

from plants import CartPole
from train.cartpole.__main__ import main as cartpole_main
from train.problems.rollout import ClosedLoop


def test_compiled_stack_equals_the_vmapped_and_the_per_individual_fitness(float64):
    eager = cartpole_problem(t_end=1.0)
    compiled = cartpole_problem(t_end=1.0)
    compiled.rollout.compiled = True
    g = torch.Generator().manual_seed(5)
    population = eager.space.get() + 0.3 * torch.randn(3, eager.dim, generator=g, dtype=torch.float64)
    population[1, 0] = math.nan  # a diverged individual stays diverged in the stack
    first = compiled.evaluate(population)  # on the branch-free chunks (run eagerly in the suite)
    again = compiled.evaluate(population)
    for result in (first, again):
        torch.testing.assert_close(result.fitness, eager.evaluate(population).fitness, rtol=0, atol=1e-10)
        torch.testing.assert_close(result.fitness, eager.evaluate_loop(population).fitness, rtol=0, atol=1e-10)
    assert first.diverged.tolist() == [False, True, False]
    assert first.fitness[[0, 2]].unique().numel() == 2


def test_the_stack_is_individual_major_and_starts_every_individual_at_the_same_states(float64):
    ctl = LinearFeedback()
    x0 = torch.tensor([[0.0, 0.2, 0.0, 0.0], [0.0, -0.1, 0.0, 0.0]])
    loop = ClosedLoop(ctl, CartPole(), t_end=0.5, dt=0.025)
    gains = dict(ctl.named_parameters())
    params = {k: torch.stack([v.detach(), 2 * v.detach()]) for k, v in gains.items()}
    with torch.no_grad():
        states, actions = loop.stack(params, x0)
        ref_states, ref_actions = loop(x0)
    assert states.shape == (21, 4, 4) and actions.shape == (20, 4)
    torch.testing.assert_close(states[:, :2], ref_states, rtol=0, atol=1e-12)  # individual 0: the module's own gains
    torch.testing.assert_close(actions[:, :2], ref_actions, rtol=0, atol=1e-12)
    torch.testing.assert_close(states[0], x0.repeat(2, 1))
    assert not torch.allclose(actions[:, 2:], actions[:, :2])  # doubled gains push harder


def test_compiled_takes_a_bool():
    with pytest.raises(TypeError, match="`compiled` must be True or False"):
        ClosedLoop(LinearFeedback(), CartPole(), t_end=1.0, dt=0.025, compiled="yes")


def test_evolve_command_takes_a_compile_choice(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        cartpole_main(["evolve", "--compile", "maybe", "--out", str(tmp_path / "a")])
    assert stop.value.code == 2
    assert "--compile" in capsys.readouterr().err
    cartpole_main(["evolve", "--generations", "1", "--population", "4", "--t-end", "0.1", "--compile", "off",
                   "--out", str(tmp_path / "b"), "--no-progress"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["generations"] == 1 and math.isfinite(summary["best_f1"])


def test_a_resumed_evolution_keeps_the_path_it_started_on(tmp_path, monkeypatch):
    from train.cartpole import experiments
    from train.runs.checkpoint import load_checkpoint

    monkeypatch.setattr(experiments, "COMPILE_FROM", 3)
    out = tmp_path / "run"
    experiments.evolve(2, 4, 0, out, False, 0.2, progress=False)  # below the threshold: eager
    assert load_checkpoint(out / "checkpoint.pt")["config"]["compiled"] is False
    # four generations would compile a fresh run; the resumed one stays eager
    built, original = [], experiments.cartpole_problem

    def spy(*args, **kwargs):
        built.append(kwargs["compiled"])
        return original(*args, **kwargs)

    monkeypatch.setattr(experiments, "cartpole_problem", spy)
    result = experiments.evolve(4, 4, 0, out, True, 0.2, progress=False)
    assert built == [False] and result["generations"] == 4
    with pytest.raises(ValueError, match="differs in: compiled"):
        experiments.evolve(5, 4, 0, out, True, 0.2, progress=False, compiled=True)


def test_each_individual_starts_from_its_own_initial_state(float64):
    from test_train import field_controller

    from train.problems.params import ParameterSpace

    ctl = field_controller()
    space = ParameterSpace(ctl, ["representation.rest"])  # the resting level is also the field's initial state
    x0 = torch.tensor([[0.0, 0.2, 0.0, 0.0], [0.0, -0.1, 0.0, 0.3]])
    loop = ClosedLoop(ctl, CartPole(), t_end=0.2, dt=0.025)
    rests = torch.tensor([[-0.5], [0.4]])  # above zero the whole field fires at once
    with torch.no_grad():
        states, actions = loop.stack(space.stacked(rests), x0)
        for i, rest in enumerate(rests):
            space.set(rest)
            ref_states, ref_actions = loop(x0)
            torch.testing.assert_close(states[:, 2 * i:2 * i + 2], ref_states, rtol=0, atol=1e-12)
            torch.testing.assert_close(actions[:, 2 * i:2 * i + 2], ref_actions, rtol=0, atol=1e-12)
    assert not torch.allclose(actions[:, :2], actions[:, 2:])


COMPILED_POPULATION = """
import json, sys, torch
torch.set_default_dtype(torch.float64)
from plants import CartPole, compiled
from train.cartpole.controllers import evolvable
from train.cartpole.problem import start_states
from train.problems import rollout
from train.problems.rollout import ClosedLoop
rollout.POPULATION_CHUNK = 2  # a program of two unrolled steps: its compile time grows with the steps it unrolls
built = []
original = compiled._build
compiled._build = lambda *a: (built.append(1), original(*a))[1]
controller = evolvable(seed=0)
names = ["input_connection.kernel.values", "representation.kernel.values"]
g = torch.Generator().manual_seed(3)
x0 = start_states("grid")[::7]
gaps = []
for scale, length in ((0.05, 0.5), (0.3, 0.6)):  # other parameter sets, and a pole the program was not built on
    plant = CartPole(l=length)
    base = torch.cat([dict(controller.named_parameters())[n].detach() for n in names])
    stacked = base + scale * torch.randn(2, 42, generator=g)
    params = {names[0]: stacked[:, :21], names[1]: stacked[:, 21:]}  # views, as ParameterSpace.stacked gives
    results = []
    for on in (False, True):
        loop = ClosedLoop(controller, plant, t_end=1.0, dt=0.025, compiled=on)
        with torch.no_grad():
            results.append(loop.stack(params, x0))
    gaps.append(max(float((a - b).abs().max()) for a, b in zip(*results)))
print(json.dumps({"built": len(built), "gaps": gaps}))
"""


@pytest.mark.xdist_group("compiled_population")  # beside the compiled walk's group: both compile for tens of seconds
def test_a_compiled_population_equals_the_reference_for_every_parameter_set_and_plant(tmp_path):
    env = {**os.environ, "TORCHFIELD_COMPILE": "1", "TORCHFIELD_CACHE": str(tmp_path), "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.getcwd()}
    run = subprocess.run([sys.executable, "-c", COMPILED_POPULATION], env=env, capture_output=True, text=True,
                         timeout=900, cwd=str(tmp_path), check=False)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "could not be compiled" not in run.stderr
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["built"] == 1  # one program serves both parameter sets and both poles
    assert max(result["gaps"]) < 1e-10, result
