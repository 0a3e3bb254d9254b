"""A walker population in one batch (plants.PopulationLaw): P individuals x K starts as one rollout
against P separate rollouts, through the tuner's problem, and its refusals."""

import math

import pytest
import torch

from plants import ConstantGain, PopulationLaw, SimplestWalker, SwingLegPD, population_walker
from train.problems.problem import RolloutProblem
from train.walker.controllers import walker as chapter_walker
from train.walker.gainmap import load_map
from train.walker.tuning import PARAMETERS, check_points, problem
from train.walker.walk import Walk

V = torch.tensor([[0.02, -0.39], [0.1, -0.2], [0.3, -0.05]], dtype=torch.float64)  # the last one falls


def _sets(law, names, p, seed=0, spread=0.05):
    own = dict(law.named_parameters())
    g = torch.Generator().manual_seed(seed)
    return {n: own[n].detach()[None].repeat(p, *[1] * own[n].ndim)
            * (1 + spread * torch.randn(p, *own[n].shape, generator=g, dtype=own[n].dtype)) for n in names}


def _alone(walker, sets, i, v, t_end):
    """Individual ``i``'s walks on the walker itself, its parameters written in and restored."""
    own = dict(walker.hip.law.named_parameters())
    saved = {n: own[n].detach().clone() for n in sets}
    try:
        for n, value in sets.items():
            own[n].data.copy_(value[i])
        with torch.no_grad():
            return walker.rollout(v, t_end)
    finally:
        for n, value in saved.items():
            own[n].data.copy_(value)


def test_p_individuals_in_one_batch_equal_p_separate_walks(float64):
    walker = chapter_walker("smnf")
    sets = _sets(walker.hip.law, list(PARAMETERS.values()), p=3)
    with torch.no_grad():
        together = population_walker(walker, sets).rollout(V.repeat(3, 1), 3.0)
    assert together.fallen.tolist() == [False, False, True] * 3
    for i in range(3):
        alone, part = _alone(walker, sets, i, V, 3.0), together.rows(3 * i, 3 * i + 3)
        for name in ("states", "torque", "gain", "effort", "strike_times", "poincare", "fall_time"):
            torch.testing.assert_close(getattr(part, name), getattr(alone, name), rtol=0, atol=1e-12,
                                       equal_nan=True, msg=name)
        assert torch.equal(part.strikes, alone.strikes) and torch.equal(part.fallen, alone.fallen)
    assert len({round(float(e), 6) for e in together.effort[0::3]}) == 3  # the individuals do differ


def test_a_population_of_constant_gains_with_a_nan_individual(float64):
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(ConstantGain(100.0)))
    k = torch.tensor([60.0, math.nan, 150.0])
    with torch.no_grad():
        together = population_walker(walker, {"k": k}).rollout(V[:2].repeat(3, 1), 2.0)
    assert together.fallen.tolist() == [False, False, True, True, False, False]
    for i in (0, 2):
        with torch.no_grad():
            alone = SimplestWalker(gamma=0.004, hip=SwingLegPD(float(k[i]))).rollout(V[:2], 2.0)
        torch.testing.assert_close(together.rows(2 * i, 2 * i + 2).states, alone.states, rtol=0, atol=1e-12)
        torch.testing.assert_close(together.effort[2 * i:2 * i + 2], alone.effort, rtol=0, atol=1e-12)


def test_the_tuners_problem_scores_a_generation_in_one_batch_as_one_by_one(float64):
    points = check_points(every=8)  # 9 starts
    required = torch.ones(points.shape[0], dtype=torch.bool)
    prob = problem(load_map(), required, points, t_end=2.0, t_check=1.5, dt=0.02)
    part = prob.parts[1]
    assert isinstance(part, RolloutProblem) and isinstance(part.rollout, Walk)
    x = part.space.get()
    population = torch.stack([x, x + 0.05, x - 0.05, x.clone().fill_(math.nan)])
    batched = prob.evaluate(population)
    looped = [p.evaluate_loop(population) for p in prob.parts]
    fitness = looped[0].fitness + looped[1].fitness
    torch.testing.assert_close(batched.fitness[:3], fitness[:3], rtol=0, atol=1e-12)
    assert batched.diverged.tolist() == [False, False, False, True] and batched.fitness[3] == -math.inf


def test_population_refusals(float64):
    law = chapter_walker("smnf").hip.law
    tau = dict(law.named_parameters())["field.tau"].detach()
    with pytest.raises(ValueError, match="field.tau_x"):
        PopulationLaw(law, {"field.tau_x": tau[None]})
    with pytest.raises(ValueError, match=r"params\['field.tau'\].*one row per individual"):
        PopulationLaw(law, {"field.tau": tau})
    with pytest.raises(ValueError, match="same number"):
        PopulationLaw(law, {"field.tau": tau.repeat(2), "field.rest": dict(law.named_parameters())["field.rest"]
                            .detach().repeat(3)})
    with pytest.raises(ValueError, match="at least one"):
        PopulationLaw(law, {})
    pop = PopulationLaw(law, {"field.tau": tau.repeat(2)})
    with pytest.raises(TypeError, match="not a PopulationLaw"):
        PopulationLaw(pop, {"field.tau": tau.repeat(2)})
    with pytest.raises(ValueError, match="2 equal blocks"):
        pop.context(V)
    walker = SimplestWalker(hip=SwingLegPD(ConstantGain(100.0)))
    twin = population_walker(walker, {"k": torch.tensor([50.0, 80.0], requires_grad=True)})
    with pytest.raises(ValueError, match="without autograd"):
        twin.rollout(V[:1].repeat(2, 1).requires_grad_(True), 1.0)
    with pytest.raises(ValueError, match="hip law"):
        population_walker(SimplestWalker(), {"k": torch.tensor([1.0])})
    one = population_walker(chapter_walker("smnf"), {"field.tau": tau[None]})  # P = 1: no graph either
    with pytest.raises(ValueError, match="without autograd"):
        one.rollout(V[:1].requires_grad_(True), 1.0)


class _Checking(torch.nn.Module):
    """A per-strike policy with a parameter and a Python branch on values, which vmap cannot map."""

    def __init__(self):
        super().__init__()
        self.k = torch.nn.Parameter(torch.tensor(100.0, dtype=torch.float64))

    def forward(self, v):
        if bool((v[:, 0] < 0).any()):
            raise ValueError("theta must be >= 0 at a heel strike")
        return self.k.expand(v.shape[0])


def test_a_law_vmap_cannot_map_is_refused_and_its_generation_runs_one_by_one(float64):
    from plants import StrikePolicy
    from plants.population import NotMappable

    policy = _Checking()
    walker = SimplestWalker(gamma=0.004, hip=SwingLegPD(StrikePolicy(policy)))
    with pytest.raises(NotMappable, match="cannot be mapped over parameter sets"):
        population_walker(walker, {"policy.k": torch.tensor([60.0, 100.0])})
    prob = RolloutProblem(Walk(walker, t_end=1.0, dt=0.01, controller=policy), V[:2], lambda record, dt: -record.effort)
    population = torch.tensor([[60.0], [100.0], [150.0]])
    batched, looped = prob.evaluate(population), prob.evaluate_loop(population)
    torch.testing.assert_close(batched.fitness, looped.fitness, rtol=0, atol=1e-12)
