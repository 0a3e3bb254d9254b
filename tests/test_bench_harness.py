"""Issue 7: the benchmark harness runs in a tiny configuration, and the allocator setting."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def test_reuse_freed_memory_accepts_and_validates():
    from torchfield import reuse_freed_memory

    if sys.platform.startswith("linux"):
        assert reuse_freed_memory() is True  # glibc
    for bad in (0, -5, 2**40, 1.5):
        with pytest.raises(ValueError, match="threshold"):
            reuse_freed_memory(bad)


def test_harness_writes_json_and_markdown(tmp_path, monkeypatch):
    import bench.__main__ as harness
    import bench.roofline as roofline

    monkeypatch.setattr(roofline, "BATCH", 16)
    out = tmp_path / "b.json"
    results = harness.main(["--quick", "--only", "roofline", "--json", str(out)])
    data = json.loads(out.read_text())
    rows = data["benchmarks"]["roofline"]["rows"]
    assert [r["batch"] for r in rows] == [16] * len(rows) and len(rows) == 6
    assert all(r["passes"] > 0 and r["step_us"] > 0 for r in rows)
    assert {"cpu", "torch", "torch_threads"} <= set(data["machine"])
    md = out.with_suffix(".md").read_text()
    assert "| case |" in md and "roofline" in md and results["quick"] is True


def test_harness_records_a_missing_peer_as_skipped(tmp_path, monkeypatch):
    import bench.__main__ as harness

    monkeypatch.setitem(harness.BENCHMARKS, "roofline", "bench.peers.no_such_peer")
    data = harness.main(["--quick", "--only", "roofline", "--json", str(tmp_path / "s.json")])
    assert "skipped" in data["benchmarks"]["roofline"]
    assert "skipped" in (tmp_path / "s.md").read_text()


def test_generation_benchmark_runs_tiny_and_batched_equals_loop():
    from bench.generation import generation_case

    row = generation_case(population=4, states=2, t_end=0.5, dt=0.025, loop_individuals=2)
    assert row["max_fitness_difference"] < 1e-3 and row["batched_s"] > 0 and row["loop_s"] > 0


def test_compiled_benchmark_checks_agreement_before_timing():
    import torch

    from bench.compiled import run

    result = run(quick=True, batch=16)
    assert [r["case"] for r in result["rows"]] == ["field 21 rk4", "cart-pole plant rk4"]
    for row in result["rows"]:
        assert row["elements_differing"] == 0 and row["max_abs_diff"] < 1e-5
        assert row["eager_us"] > 0 and row["compiled_us"] > 0
    torch._dynamo.reset()
