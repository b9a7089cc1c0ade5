"""Soak: a labelled bag replayed in a loop at its recorded 10 Hz into the inference and the
adaptation node for ``--minutes``, an adaptation run requested every ``--adapt-every`` minutes.

    .venv/bin/python -m benchmarks.soak [--minutes 5] [--adapt-every 3] [--bag X.mcap]
        [--checkpoint M.pt] [--steps 20] [--json OUT.json]

The bag is the real KITTI drive 0005 (its first ``--kitti-frames`` frames, converted once as
``dadt bag from-kitti`` does) when the data cache holds it, else the sample bag ``dadt bringup``
uses. Each minute prints one line:

- resident memory (MB) of the inference node, the adaptation node and its training worker;
- clouds in (seen on /points by this process), received, answered, skipped and rejected by the
  inference node, and its latency p50/p95 (ms, its rolling window);
- unexplained drops: clouds the node received and neither answered, skipped nor rejected;
- adaptation runs accepted/rejected/failed (diverged and interrupted count as failed here),
  models swapped into the detector, and the drops unexplained in minutes holding a swap
  ("lost across swaps").

At the end: a summary with the issue's targets (memory growth after the first 5 minutes, or
after the first minute in shorter runs, under 5 %; 0 crashes; 0 unexplained drops; every
accepted run swapped in with 0 frames lost) and, with ``--json``, the same as JSON. Exit code 0
when no process crashed. The 60-minute soak is ``--minutes 60``.
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from benchmarks import harness
from dadt_ros.paths import cache_dir, config_dir

WARM_UP_MIN = 5  # memory growth is measured from here (the target)
SETTLE_S = 10.0  # at the end, how long an accepted run may take to show as swapped in


def soak_bag(kitti_frames: int) -> tuple[Path, str]:
    """The KITTI 0005 bag (made once in the cache from the shared data), else the bringup
    sample bag."""
    from dadt_ros.data.shared_data import SharedDataMissing, kitti_0005_root

    try:
        kitti: Path | None = kitti_0005_root()  # extracted into the cache once
    except SharedDataMissing:
        kitti = None
    if kitti is not None:
        path = cache_dir() / "bags" / f"kitti_0005_{kitti_frames}.mcap"
        if not path.exists():
            from dadt_ros.data.bags import write_bag
            from dadt_ros.data.kitti import KittiDataset

            dataset = KittiDataset(kitti)
            path.parent.mkdir(parents=True, exist_ok=True)
            count = min(kitti_frames, len(dataset))
            write_bag(path, (dataset[i] for i in range(count)))
        return path, f"KITTI 0005, first {kitti_frames} frames"
    from dadt_ros.bringup.run import default_bag

    return default_bag(), "sample bag (no KITTI 0005 in the cache)"


def rss_mb(pid: int | None) -> float | None:
    if not pid:
        return None
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


@dataclass
class Minute:
    minute: int
    elapsed_s: float
    rss_inference_mb: float | None
    rss_adaptation_mb: float | None
    rss_worker_mb: float | None
    clouds_in: int
    received: int
    answered: int
    skipped: int
    rejected: int
    latency_p50_ms: float
    latency_p95_ms: float
    unexplained_drops: int
    runs_accepted: int
    runs_rejected: int
    runs_failed: int
    swaps: int
    lost_across_swaps: int

    def format(self) -> str:
        def mb(value: float | None) -> str:
            return "-" if value is None else f"{value:.0f}"

        return (
            f"t {self.elapsed_s:6.0f} s  RSS MB inf {mb(self.rss_inference_mb)} adapt "
            f"{mb(self.rss_adaptation_mb)} worker {mb(self.rss_worker_mb)}  clouds in "
            f"{self.clouds_in} recv {self.received} answered {self.answered} skipped "
            f"{self.skipped} rejected {self.rejected}  p50 {self.latency_p50_ms:.1f} p95 "
            f"{self.latency_p95_ms:.1f} ms  unexplained {self.unexplained_drops}  runs "
            f"{self.runs_accepted}/{self.runs_rejected}/{self.runs_failed} acc/rej/fail  "
            f"swaps {self.swaps} lost {self.lost_across_swaps}"
        )


@dataclass
class SoakResult:
    bag: str
    minutes: list[Minute] = field(default_factory=list)
    crashes: dict[str, int | None] = field(default_factory=dict)
    exits: dict[str, int] = field(default_factory=dict)
    runs_requested: int = 0
    rss_growth_percent: dict[str, float | None] = field(default_factory=dict)
    targets: dict[str, bool] = field(default_factory=dict)


def _count(values: dict[str, str], key: str) -> int:
    try:
        return int(values.get(key, 0))
    except ValueError:
        return 0


def _float(values: dict[str, str], key: str) -> float:
    try:
        return float(values.get(key, "nan"))
    except ValueError:
        return float("nan")


def _growth(series: list[float | None], start: int) -> float | None:
    values = [v for v in series[start:] if v is not None]
    if len(values) < 2:
        return None
    return 100.0 * (max(values[1:]) - values[0]) / values[0]


class Soak:
    def __init__(self, args: argparse.Namespace, work_dir: Path) -> None:
        from dadt_ros.bringup.processes import network_env

        self.args, self.work_dir = args, work_dir
        self.env = network_env()
        self.env.setdefault("ROS_DOMAIN_ID", str(random.randint(150, 229)))
        os.environ.update({k: v for k, v in self.env.items() if k not in os.environ})
        self.children: dict[str, Any] = {}
        self.stop = threading.Event()
        self.clouds_in = 0
        self._lock = threading.Lock()

    def _argv(self, module: str, overrides: dict[str, Any]) -> list[str]:
        from dadt_ros.bringup.processes import node_argv

        return node_argv(module, [config_dir() / f"{module}.yaml"], overrides)

    def _spawn(self, name: str, argv: list[str]) -> Any:
        from dadt_ros.bringup.processes import Child

        child = Child(name, argv, self.env, self.work_dir / f"{name}.log")
        self.children[name] = child
        return child

    def _on_cloud(self, _msg: bytes) -> None:
        with self._lock:
            self.clouds_in += 1

    def run(self, bag: Path, what: str) -> SoakResult:
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2

        from dadt_ros.bringup.graph import ADAPTATION, INFERENCE, Monitor, missing_endpoints
        from dadt_ros.nodes.lifecycle import ros_node, stop_on_signals
        from dadt_ros.nodes.qos import cloud_qos

        args = self.args
        result = SoakResult(f"{bag} ({what})")
        common: dict[str, Any] = {"qos": "reliable"}
        if args.checkpoint:
            common["checkpoint"] = Path(args.checkpoint).resolve()
        adaptation = {
            **common,
            "buffer_dir": self.work_dir / "buffer",
            "train_every_n": 0,  # runs start when this script asks, every --adapt-every min
            "steps": args.steps,
            "batch_size": 2,
            "validations": 1,
        }
        with stop_on_signals(self.stop), ros_node("dadt_soak_monitor") as node:
            monitor = Monitor(node)
            node.create_subscription(
                PointCloud2, "/points", self._on_cloud, cloud_qos("reliable"), raw=True
            )
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            spinner = threading.Thread(target=executor.spin, daemon=True)
            spinner.start()
            try:
                nodes = {
                    "inference": (self._argv("inference_node", common), INFERENCE),
                    "adaptation": (self._argv("adaptation_node", adaptation), ADAPTATION),
                }
                for name, (argv, endpoints) in nodes.items():
                    child = self._spawn(name, argv)
                    if not monitor.wait_for_graph(
                        lambda e=endpoints: not missing_endpoints(node, e),
                        180,
                        self.stop,
                        alive=lambda c=child: c.code is None,
                    ):
                        raise RuntimeError(f"{name} not ready:\n{child.tail()}")
                replay = [sys.executable, "-m", "dadt_ros.commands.replay", str(bag), "--loop"]
                replay += ["--wait-topic", "/points=3", "--wait-topic", "/labels=1"]
                replay += ["--wait-timeout", "120"]
                self._spawn("replay", replay)  # it waits for the readers itself
                self._sample(monitor, result)
            finally:
                for name in ("replay", "adaptation", "inference"):
                    if name in self.children:
                        result.exits[name] = self.children[name].stop()
                executor.shutdown(timeout_sec=1.0)
                spinner.join(2.0)
        self._judge(result)
        return result

    def _sample(self, monitor: Any, result: SoakResult) -> None:
        args = self.args
        started = time.monotonic()
        next_run = args.adapt_every * 60.0 if args.adapt_every > 0 else float("inf")
        previous: Minute | None = None
        swaps_before = 0
        period = args.sample_s
        for minute in range(1, int(round(args.minutes * 60 / period)) + 1):
            due = started + minute * period
            while time.monotonic() < due and not self.stop.is_set():
                for name, child in self.children.items():
                    if child.code is not None and name not in result.crashes:
                        result.crashes[name] = child.code
                        print(f"{name} exited with {child.code}:\n{child.tail()}", flush=True)
                if result.crashes:
                    return
                if time.monotonic() - started >= next_run:
                    if monitor.status.get("state") == "idle":
                        ok, message = monitor.request_adaptation()
                        result.runs_requested += int(ok)
                        print(f"  adaptation requested: {message}", flush=True)
                    next_run += args.adapt_every * 60.0
                time.sleep(0.2)
            if self.stop.is_set():
                return
            inf, status = monitor.values("dadt_inference"), dict(monitor.status)
            runs = status.get("runs", {})
            with self._lock:
                clouds_in = self.clouds_in
            received, answered = _count(inf, "received"), _count(inf, "processed")
            skipped, rejected = _count(inf, "skipped"), _count(inf, "rejected")
            in_flight = 2  # one cloud may wait in the slot and one be in the model
            unexplained = max(
                0,
                received
                - answered
                - skipped
                - rejected
                - _count(inf, "inference_errors")
                - in_flight,
            )
            swaps = _count(inf, "updates_accepted")
            worker = status.get("pid") if status.get("state") == "running" else None
            adaptation = self.children["adaptation"].proc.pid
            earlier = previous.unexplained_drops if previous else 0
            lost = (previous.lost_across_swaps if previous else 0) + (
                max(0, unexplained - earlier) if swaps > swaps_before else 0
            )
            current = Minute(
                minute=minute,
                elapsed_s=time.monotonic() - started,
                rss_inference_mb=rss_mb(self.children["inference"].proc.pid),
                rss_adaptation_mb=rss_mb(adaptation),
                rss_worker_mb=rss_mb(worker),
                clouds_in=clouds_in,
                received=received,
                answered=answered,
                skipped=skipped,
                rejected=rejected,
                latency_p50_ms=_float(inf, "latency_p50_ms"),
                latency_p95_ms=_float(inf, "latency_p95_ms"),
                unexplained_drops=unexplained,
                runs_accepted=int(runs.get("accepted", 0)),
                runs_rejected=int(runs.get("rejected", 0)),
                runs_failed=sum(int(runs.get(k, 0)) for k in ("failed", "diverged", "interrupted")),
                swaps=swaps,
                lost_across_swaps=lost,
            )
            swaps_before = swaps
            result.minutes.append(current)
            print(current.format(), flush=True)
            previous = current
        self._settle(monitor, result)

    def _settle(self, monitor: Any, result: SoakResult) -> None:
        """Let a run accepted in the last seconds reach the detector before the verdict: the
        update is swapped in at the next frame and shows in the next diagnostics message."""
        if not result.minutes:
            return
        last = result.minutes[-1]
        deadline = time.monotonic() + SETTLE_S
        while True:
            accepted = int(dict(monitor.status).get("runs", {}).get("accepted", 0))
            swaps = _count(monitor.values("dadt_inference"), "updates_accepted")
            if swaps >= accepted or time.monotonic() >= deadline:
                break
            time.sleep(0.2)
        last.runs_accepted, last.swaps = accepted, swaps

    def _judge(self, result: SoakResult) -> None:
        minutes = result.minutes
        start = WARM_UP_MIN if len(minutes) > WARM_UP_MIN + 1 else 0
        for name in ("inference", "adaptation"):
            series = [getattr(m, f"rss_{name}_mb") for m in minutes]
            result.rss_growth_percent[name] = _growth(series, start)
        last = minutes[-1] if minutes else None
        result.crashes.update(
            {n: c for n, c in result.exits.items() if c not in (0, None) and n != "replay"}
        )
        growth = [g for g in result.rss_growth_percent.values() if g is not None]
        result.targets = {
            "rss_growth_under_5_percent": bool(growth) and max(growth) < 5.0,
            "no_crashes": not result.crashes,
            "no_unexplained_drops": last is not None and last.unexplained_drops == 0,
            "accepted_runs_swapped_in": last is not None and last.swaps == last.runs_accepted,
            "no_frames_lost_across_swaps": last is not None and last.lost_across_swaps == 0,
        }


def main() -> int:
    parser = harness.parser(__doc__)
    parser.add_argument("--minutes", type=float, default=5.0)
    parser.add_argument("--adapt-every", type=float, default=3.0, help="minutes; 0: never")
    parser.add_argument("--bag", type=Path, help="labelled bag (default: KITTI 0005, see above)")
    parser.add_argument("--kitti-frames", type=int, default=50)
    parser.add_argument("--checkpoint", type=Path, help="model of both nodes (default: shipped)")
    parser.add_argument("--steps", type=int, default=20, help="optimiser steps per run")
    parser.add_argument(
        "--sample-s", type=float, default=60.0, help="seconds per printed line (a 'minute')"
    )
    parser.add_argument("--work-dir", type=Path, help="buffer and logs (default: a temporary one)")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    bag, what = (args.bag, "given") if args.bag else soak_bag(args.kitti_frames)
    print(
        f"soak: {args.minutes:g} min of {bag} ({what}) in a loop at its recorded rate; a run "
        f"every {args.adapt_every:g} min",
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="dadt_soak_") as folder:
        work_dir = args.work_dir or Path(folder)
        work_dir.mkdir(parents=True, exist_ok=True)
        result = Soak(args, work_dir).run(bag, what)
    print("summary:")
    print(f"  runs requested {result.runs_requested}; exits {result.exits}")
    growth = {k: (None if v is None else round(v, 2)) for k, v in result.rss_growth_percent.items()}
    print(f"  RSS growth % (after minute {WARM_UP_MIN} when run that long): {growth}")
    for target, met in result.targets.items():
        print(f"  {'PASS' if met else 'FAIL'} {target}")
    harness.write_json(args.json, asdict(result))
    return 1 if result.crashes else 0


if __name__ == "__main__":
    raise SystemExit(main())
