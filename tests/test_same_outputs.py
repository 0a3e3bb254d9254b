"""The check that two checkouts give the same command outputs: its normalisation and one command."""

from pathlib import Path

from bench import same_outputs

ROOT = Path(__file__).resolve().parents[1]


def test_only_clocks_and_the_run_folder_are_normalised(tmp_path):
    text = f'{{"best": 1.5, "seconds": 0.2513, "train_seconds": 3.1}} [00:10<00:10,  1.2s/it] {tmp_path}/log'
    assert same_outputs._normal(text, tmp_path) == '{"best": 1.5, "seconds": T, "train_seconds": T} T OUT/log'
    assert same_outputs._normal('{"best": 1.51}', tmp_path) != same_outputs._normal('{"best": 1.52}', tmp_path)


def test_a_tree_gives_its_own_outputs_and_a_refused_command_is_compared_too(tmp_path):
    result = same_outputs.compare(ROOT, ["train-bad-population"], tmp_path)
    assert result["same"] == result["of"] == 1
    assert result["rows"][0]["exit"] == 2  # `error: ...`, status 2, compared like any output
