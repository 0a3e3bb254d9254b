"""A run's parts by name and digest: equal for the same thing in any process, different for another."""

import functools
import subprocess
import sys

import torch

from plants import CartPole
from train.runs.identity import identity


def f1(states, actions, dt):
    return states[..., 1].abs().mean(0)


def f2(states, actions, dt):
    return states[..., 0].abs().mean(0)


def scaled(k):
    return lambda states, actions, dt: k * states[..., 1].abs().mean(0)


class Weighted:
    def __init__(self, w):
        self.w = w

    def __call__(self, states, actions, dt):
        return self.w * states[..., 1].abs().mean(0)


def test_functions_differ_by_code_closure_and_settings():
    assert identity(f1) == identity(f1)
    assert identity(f1)["name"].endswith("f1") and identity(f1) != identity(f2)
    assert identity(scaled(2.0)) == identity(scaled(2.0)) and identity(scaled(2.0)) != identity(scaled(3.0))
    assert identity(scaled(torch.tensor(2.0))) != identity(scaled(torch.tensor(2.5)))  # a tensor by its values
    assert identity(functools.partial(f1)) != identity(f1)
    assert identity(Weighted(1.0)) == identity(Weighted(1.0)) != identity(Weighted(2.0))


def test_tensors_and_modules_by_values_or_structure():
    a = torch.tensor([[0.0, 0.3, 0.0, 0.0]])
    assert identity(a) == identity(a.clone()) and identity(a)["name"] == "tensor(1, 4) float32"
    assert identity(a) != identity(a + 1e-7) and identity(a) != identity(a.double())
    assert identity(CartPole()) == identity(CartPole()) != identity(CartPole(m=0.12))
    one, other = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
    assert identity(one) != identity(other)  # their random weights
    assert identity(one, values=False) == identity(other, values=False) != identity(torch.nn.Linear(3, 1),
                                                                                      values=False)


def test_the_digest_is_the_same_in_another_process():
    script = ("import sys; sys.path.insert(0, 'tests')\n"
              "from test_identity import f1, scaled, Weighted\n"
              "from train.runs.identity import identity\n"
              "print(identity(f1)['digest'], identity(scaled(2.0))['digest'], identity(Weighted(1.0))['digest'])\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.split() == [identity(f1)["digest"], identity(scaled(2.0))["digest"],
                                   identity(Weighted(1.0))["digest"]]
