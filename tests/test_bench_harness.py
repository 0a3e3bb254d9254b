"""The benchmark harness, the shared timing, and the benchmarks without a peer, on tiny configurations."""

import json
import sys
import time

import pytest
import torch

import bench.__main__ as harness
from bench import compiled, lateral_cost, population, roofline
from bench.timing import calibrate, median_time, medians, threads


def test_medians_order_and_scale_functions_timed_in_turn():
    short, long = medians([lambda: time.sleep(0.0005), lambda: time.sleep(0.004)], repeats=3, target=0.01)
    assert 0.0004 < short < 0.003 and 0.0035 < long < 0.02
    assert long / short > 1.5
    assert median_time(lambda: time.sleep(0.002), repeats=1, target=0.004) > 0.0018


def test_calibrate_sizes_the_inner_loop_to_the_target():
    assert calibrate(lambda: time.sleep(0.02), target=0.005) == 1
    inner = calibrate(lambda: time.sleep(0.001), target=0.02)
    assert 3 <= inner <= 25


def test_threads_sets_and_restores():
    before = torch.get_num_threads()
    with threads(1) as n:
        assert n == 1 == torch.get_num_threads()
    assert torch.get_num_threads() == before


def test_reuse_freed_memory_accepts_and_validates():
    from train.runs.allocator import reuse_freed_memory

    if sys.platform.startswith("linux"):
        assert reuse_freed_memory() is True  # glibc
    for bad in (0, -5, 2**40, 1.5):
        with pytest.raises(ValueError, match="threshold"):
            reuse_freed_memory(bad)


def test_every_registered_benchmark_is_a_module_with_run():
    import importlib
    import inspect

    for key, name in harness.BENCHMARKS.items():
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:  # a peer of the `bench` extra
            assert err.name in ("neuralfields", "gymnasium", "torchdiffeq"), key
            continue
        assert list(inspect.signature(module.run).parameters)[0] == "quick", key
        assert not hasattr(module, "main"), f"{key}: benchmarks run through python -m bench only"


def test_harness_writes_json_and_markdown(tmp_path, monkeypatch):
    monkeypatch.setattr(roofline, "BATCH", 16)
    out = tmp_path / "b.json"
    results = harness.main(["--quick", "--only", "roofline", "--json", str(out)])
    data = json.loads(out.read_text())
    rows = data["benchmarks"]["roofline"]["rows"]
    assert [r["batch"] for r in rows] == [16] * 6
    for r in rows:
        assert r["passes"] == pytest.approx(r["step_us"] / r["pass_us"]) and r["passes"] > 0
        assert r["cold_passes"] == pytest.approx(r["step_us"] / r["cold_pass_us"])
        graded = r["case"].startswith("field") and r["case"].endswith("rk4")  # the 20-pass target
        assert (r["target"] is not None) == graded and (r["met"] is not None) == graded
    assert data["benchmarks"]["roofline"]["seconds"] > 0 and "other_processes_cores" in data["benchmarks"]["roofline"]
    assert {"cpu", "torch", "torch_threads"} <= set(data["machine"])
    md = out.with_suffix(".md").read_text()
    assert "| case |" in md and "(`roofline`" in md and results["quick"] is True


def test_harness_records_a_missing_peer_or_a_failure_as_skipped(tmp_path, monkeypatch):
    monkeypatch.setitem(harness.BENCHMARKS, "roofline", "bench.no_such_peer")
    monkeypatch.setitem(harness.BENCHMARKS, "compiled", "json")  # a module without run()
    data = harness.main(["--quick", "--only", "roofline", "compiled", "--json", str(tmp_path / "s.json")])
    assert "not installed" in data["benchmarks"]["roofline"]["skipped"]
    assert "AttributeError" in data["benchmarks"]["compiled"]["skipped"]
    assert (tmp_path / "s.md").read_text().count("skipped") == 2


@pytest.mark.parametrize("argv, word", [
    (["--threads", "0"], "--threads"),
    (["--device", "cuda:7"], "--device"),
    (["--json", "{tmp}"], "--json"),  # a folder
    (["--json", "{tmp}/file.txt/b.json"], "--json"),  # a file where the folder would be
])
def test_the_harness_refuses_bad_options_before_any_benchmark_runs(tmp_path, monkeypatch, capsys, argv, word):
    (tmp_path / "file.txt").write_text("")
    ran = []
    monkeypatch.setattr(harness, "run_one", lambda key, quick: ran.append(key) or {"seconds": 0})
    with pytest.raises(SystemExit) as stop:
        harness.main([a.format(tmp=tmp_path) for a in argv] + ["--only", "roofline"])
    assert stop.value.code == 2 and ran == []
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and word in err and "\n" not in err


def test_lateral_algorithms_agree_before_they_are_timed(monkeypatch):
    monkeypatch.setattr(lateral_cost, "QUICK_CASES", (((21,), 10), ((9, 9), 2)))
    monkeypatch.setattr(lateral_cost, "QUICK_BATCHES", (1, 3))
    result = lateral_cost.run(quick=True)
    assert result["check"]["passed"] and result["check"]["max_rel_diff_between_algorithms"] < 1e-5
    assert len(result["rows"]) == 4
    for row in result["rows"]:
        assert row["auto"] in lateral_cost.ALGORITHMS and row["auto_over_best"] >= 1.0
        assert all(row[f"{m}_us"] > 0 for m in lateral_cost.ALGORITHMS)


def test_generation_batched_equals_loop():
    row = population.generation(population=3, states=1, t_end=0.25, dt=0.025, loop_individuals=2)
    assert row["max_fitness_difference"] < 1e-4
    assert row["batched_s"] > 0 and row["loop_s"] > 0
    assert row["speedup"] == pytest.approx(row["loop_s"] / row["batched_s"])


def test_compiled_step_is_checked_against_eager():
    from plants import CartPole

    plant = CartPole()
    x, force = 0.1 * torch.randn(8, 4), torch.randn(8)
    row = compiled.compare("plant", lambda x, f: plant.step(x, f, dt=0.025), (x, force), backend="aot_eager",
                           repeats=1, target=0.001)
    torch._dynamo.reset()
    assert row["elements_differing"] == 0 and row["max_abs_diff"] < 1e-6
    assert row["eager_us"] > 0 and row["compiled_us"] > 0
    assert row["speedup"] == pytest.approx(row["eager_us"] / row["compiled_us"])


def test_gpu_script_runs_its_checks_on_the_cpu_and_says_when_untested(monkeypatch):
    from bench import gpu

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert gpu.main([]) == {"untested": "no GPU available (torch.cuda.is_available() is False)"}
    previous = torch.get_default_dtype()
    try:
        result = gpu.main(["--device", "cpu", "--quick", "--no-compile"])  # the same code, CPU against CPU
    finally:
        torch.set_default_dtype(previous)
    assert result["all_agree"] and len(result["rows"]) == 6
    assert {r["case"].split(",")[0] for r in result["rows"]} >= {"walker strides rk4 dt 0.1", "SMNF closed loop"}
