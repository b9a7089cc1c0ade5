"""CI-sized runs of the long benchmarks: benchmarks/soak.py for a minute (a small simulated bag
and a tiny model, an adaptation run requested early) and benchmarks/fuzz.py with a few hundred
malformed clouds. Both print their numbers; here their JSON results are checked."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

from adaptation_data import sensor_frames, tiny_checkpoint
from ros_harness import ros_env, scaled

from dadt_ros.data.bags import write_bag
from dadt_ros.paths import REPO_DIR


def _run(argv: list[str], timeout: float) -> subprocess.CompletedProcess:
    done = subprocess.run(
        [sys.executable, *argv],
        env=ros_env(),
        cwd=REPO_DIR,
        capture_output=True,
        text=True,
        timeout=scaled(timeout),
    )
    print(done.stdout[-4000:], done.stderr[-4000:])
    return done


def test_soak_for_half_a_minute_crashes_nothing_and_accounts_for_every_cloud(ros_domain, tmp_path):
    """The soak benchmark's checks on a short run (CI time); benchmarks/soak.py runs it long."""
    bag = write_bag(tmp_path / "sim.mcap", sensor_frames(20, seed=3)).path
    checkpoint = tiny_checkpoint(tmp_path / "v0.pt")
    out = tmp_path / "soak.json"
    argv = ["-m", "benchmarks.soak", "--minutes", "0.5", "--sample-s", "10"]
    argv += ["--adapt-every", "0.1", "--steps", "2", "--bag", str(bag)]
    argv += ["--checkpoint", str(checkpoint), "--json", str(out)]
    argv += ["--work-dir", str(tmp_path / "work")]
    done = _run(argv, 30 + 60)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(out.read_text())
    assert result["crashes"] == {} and result["exits"] == {
        "replay": 0,
        "adaptation": 0,
        "inference": 0,
    }
    minutes = result["minutes"]
    assert len(minutes) == 3 and "t " in done.stdout and "RSS MB inf" in done.stdout
    last = minutes[-1]
    assert last["clouds_in"] > 100 and last["answered"] > 0
    assert last["received"] >= last["answered"] + last["skipped"] + last["rejected"]
    assert last["unexplained_drops"] == 0 and last["lost_across_swaps"] == 0
    assert all(m["rss_inference_mb"] and m["rss_adaptation_mb"] for m in minutes)
    assert result["runs_requested"] >= 1
    assert last["swaps"] == last["runs_accepted"]  # every accepted run swapped in
    assert set(result["targets"]) >= {"no_crashes", "no_unexplained_drops"}
    assert result["targets"]["no_crashes"] and result["targets"]["no_unexplained_drops"]


def test_fuzz_with_a_few_hundred_malformed_clouds(ros_domain, tmp_path):
    out = tmp_path / "fuzz.json"
    done = _run(["-m", "benchmarks.fuzz", "--count", "300", "--json", str(out)], 100)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(out.read_text())
    assert result["ok"] and result["crashes"] == 0 and result["alive_at_end"]
    assert result["malformed_sent"] == 300 and result["mismatched_reasons"] == {}
    assert sum(result["counted_by_reason"].values()) == 300
    assert len(result["sent_by_kind"]) == 12  # every kind drawn
    assert result["real_sent"] > 0 and result["real_unanswered"] == 0
