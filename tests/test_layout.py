"""The house's rules, read from the source: which way imports go, what generic code may name,
and how long a function of ``train`` may be."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ("problems", "search", "runs")  # train's generic rooms, in the order they may import
PLANTS = {"CartPole", "SimplestWalker", "WalkerEnv", "WalkerStrideEnv", "CartPoleEnv", "Walking"}


def imported(path: Path) -> set[str]:
    """The top-level package or ``train`` room each import of ``path`` names."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            names.add(base)
    return names


def sources(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


@pytest.mark.parametrize("package, forbidden", [("torchfield", ("plants", "train", "bench")),
                                                ("plants", ("train", "bench")), ("train", ("bench",))])
def test_the_packages_import_one_way(package, forbidden):
    wrong = [(str(p.relative_to(ROOT)), name) for p in sources(package) for name in imported(p)
             if name.split(".")[0] in forbidden]
    assert wrong == []


def test_trains_rooms_import_one_way_and_never_an_experiment():
    wrong = []
    for i, room in enumerate(ROOMS):
        for path in sources(f"train/{room}"):
            for name in imported(path):
                target = re.sub(r"^(\.\.|train\.)", "", name).split(".")[0] if re.match(r"^(\.\.\w|train\.)", name) \
                    else None
                if target in ROOMS[i + 1:] or target in ("cartpole", "walker", "pendulum", "fit"):
                    wrong.append((str(path.relative_to(ROOT)), name))
    assert wrong == []


def test_no_generic_module_of_train_names_a_plant_class():
    named = [(str(p.relative_to(ROOT)), node.id) for room in ROOMS for p in sources(f"train/{room}")
             for node in ast.walk(ast.parse(p.read_text())) if isinstance(node, ast.Name) and node.id in PLANTS]
    assert named == []


def test_no_function_of_train_is_longer_than_sixty_lines():
    long = [(str(p.relative_to(ROOT)), node.name, node.end_lineno - node.lineno + 1) for p in sources("train")
            for node in ast.walk(ast.parse(p.read_text()))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60]
    assert long == []
