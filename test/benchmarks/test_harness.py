"""The benchmarks' shared harness: command line, timing, percentiles, CPU line and JSON."""

from __future__ import annotations

import ast
import json
import math
import subprocess
import sys

import pytest

from benchmarks import harness
from dadt_ros.paths import REPO_DIR


def test_parser_is_described_by_the_first_paragraph_and_takes_json(tmp_path):
    parser = harness.parser("First line\nsecond line.\n\nDetails not shown.")
    assert parser.description == "First line\nsecond line."
    assert parser.parse_args([]).json is None
    assert parser.parse_args(["--json", str(tmp_path / "r.json")]).json == tmp_path / "r.json"
    with pytest.raises(SystemExit):
        harness.parser("x", json_option=False).parse_args(["--json", "r.json"])


def test_time_calls_warms_up_then_times_each_call():
    calls = []
    seconds = harness.time_calls(lambda: calls.append(1), repeats=4, warmup=2)
    assert len(calls) == 6 and len(seconds) == 4 and all(s >= 0 for s in seconds)
    with pytest.raises(ValueError, match="repeats"):
        harness.time_calls(lambda: None, repeats=0)


def test_stopwatch_times_its_block():
    with harness.Stopwatch() as watch:
        sum(range(10_000))
    assert watch.seconds > 0


def test_percentiles_and_summary_in_milliseconds():
    assert harness.percentile([1.0, 2.0, 3.0, 4.0], 50) == 2.5
    assert math.isnan(harness.percentile([], 50))
    summary = harness.summary_ms([0.001, 0.002, 0.003])
    assert summary["n"] == 3 and summary["min"] == pytest.approx(1.0)
    assert summary["p50"] == pytest.approx(2.0) and summary["max"] == pytest.approx(3.0)
    assert summary["mean"] == pytest.approx(2.0) and summary["p95"] == pytest.approx(2.9)
    empty = harness.summary_ms([])
    assert empty["n"] == 0 and math.isnan(empty["p50"])
    line = harness.format_ms([0.001, 0.003], ("p50", "max"))
    assert line == "p50     2.0 ms  max     3.0 ms"


def test_cpu_line_names_model_cores_and_torch_isa():
    info = harness.cpu_info()
    assert {"model_name", "cores", "capability", "native_bf16"} <= set(info)
    line = harness.cpu_line()
    assert line.startswith("cpu: ") and str(info["capability"]) in line
    assert f"{info['cores']} usable cores" in line


def test_write_json_adds_the_cpu_and_writes_strict_json(tmp_path):
    harness.write_json(None, {"ignored": 1})  # no --json: nothing written, no error
    path = tmp_path / "result.json"
    harness.write_json(path, {"p50": math.nan, "rows": [1.5, math.inf], "nested": {"x": 2}})
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    document = json.loads(text)
    assert document["p50"] is None and document["rows"] == [1.5, None]
    assert document["nested"] == {"x": 2} and document["cpu"] == harness.cpu_info()


def test_a_benchmark_runs_as_a_module_without_path_edits(tmp_path):
    """``python -m benchmarks.<name>`` from the checkout root, with no PYTHONPATH of ours."""
    out = tmp_path / "evaluation.json"
    env = {"PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1", "HOME": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.evaluation", "--repeats", "1", "--json", str(out)],
        cwd=REPO_DIR,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "cpu: " in done.stdout and "evaluate_kitti" in done.stdout
    result = json.loads(out.read_text())
    assert set(result) == {
        "iou_3d_dense",
        "iou_3d_spread",
        "evaluate_kitti",
        "evaluate_waymo",
        "cpu",
    }
    assert result["evaluate_kitti"]["n"] == 1


def test_every_benchmark_uses_the_harness_and_leaves_sys_path_alone():
    """A benchmark added beside the others (contention.py came later) keeps to the same shape."""
    for path in sorted((REPO_DIR / "benchmarks").glob("*.py")):
        if path.name in ("__init__.py", "harness.py"):
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        imported = {
            alias.name
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module == "benchmarks"
            for alias in node.names
        } | {
            node.module
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module
        }
        assert imported & {"harness", "benchmarks.harness"}, f"{path.name}: no harness import"
        edits = [
            node
            for node in ast.walk(tree)
            if isinstance(node, ast.Attribute)
            and node.attr == "path"
            and isinstance(node.value, ast.Name)
            and node.value.id == "sys"
        ]
        assert not edits, f"{path.name}: touches sys.path"
