"""``dadt bringup``: the inference node, the adaptation node, a bag replay (and optionally the
recorder) as separate processes on one ROS 2 graph, then a summary.

Each child runs in a session of its own, so a Ctrl-C reaches only this process, which forwards
one SIGINT to each child (replay first, the recorder last so it keeps every detection) and waits
for it to exit. A small monitor node in this process collects the nodes' ``/diagnostics``, the
adaptation ``~/status`` and the published ``ModelUpdate`` messages for the summary. Child output
goes to ``<work dir>/logs/<name>.log``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from dadt_ros.nodes.lifecycle import ros_node, stop_on_signals
from dadt_ros.paths import REPO_DIR, cache_dir

CONFIG_DIR = REPO_DIR / "config"
ADAPTATION_STATUS = "/dadt_adaptation/status"
SAMPLE_BAG = ("hdl64", 60, 7)  # sensor, frames, seed of the bag made when bags/ has none
STOP_TIMEOUT_S = 20.0
FRESH_TIMEOUT_S = 5.0  # the nodes report once a second


class BringupError(ValueError):
    """A child that failed to start or a bag that cannot be used."""


def network_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (``os.environ``) with the project's DDS defaults where unset: discovery on this
    host only, Fast DDS with the shared-memory profile of ``config/fastdds_shm.xml``."""
    env = dict(os.environ if base is None else base)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    profile = CONFIG_DIR / "fastdds_shm.xml"
    if profile.is_file():
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def default_bag() -> Path:
    """The bundled sample bag under ``bags/``, else a simulated one made once in the cache."""
    bundled = sorted(
        p
        for p in (REPO_DIR / "bags").glob("*")
        if p.suffix in (".mcap", ".db3") or (p / "metadata.yaml").is_file()
    )
    if bundled:
        return bundled[0]
    sensor, frames, seed = SAMPLE_BAG
    path = cache_dir() / "bags" / f"sim_{sensor}_{frames}_seed{seed}.mcap"
    if not path.exists():
        from dadt_ros.data.bags import write_bag
        from dadt_ros.sim import simulate

        print(f"no bag under {REPO_DIR / 'bags'}; simulating {frames} {sensor} frames to {path}")
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bag(path, simulate(sensor, frames, seed=seed))
    return path


class Child:
    """A subprocess in its own session; its output is written to ``log_path`` and kept for
    :meth:`wait_for` and :meth:`matches`."""

    def __init__(
        self, name: str, argv: list[str], env: dict[str, str], log_path: Path, ready: str = ""
    ) -> None:
        self.name, self.argv = name, argv
        self.ready_pattern = ready  # what its output says once it is up
        self.lines: list[str] = []
        self._changed = threading.Condition()
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = log_path.open("w", encoding="utf-8")
        self.log_path = log_path
        self.proc = subprocess.Popen(
            argv,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read, name=f"{name}-output", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            self._log.flush()
            with self._changed:
                self.lines.append(line.rstrip("\n"))
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    @property
    def code(self) -> int | None:
        return self.proc.poll()

    def matches(self, pattern: str) -> list[re.Match]:
        regex = re.compile(pattern)
        with self._changed:
            return [m for line in self.lines if (m := regex.search(line))]

    def tail(self, count: int = 5) -> str:
        with self._changed:
            return "\n".join(self.lines[-count:])

    def wait_for(self, pattern: str, timeout: float, stop: threading.Event) -> bool:
        """True once a line matches; False on timeout or stop; BringupError if it exits."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        seen = 0
        with self._changed:
            while not stop.is_set():
                if any(regex.search(line) for line in self.lines[seen:]):
                    return True
                seen = len(self.lines)
                if self.proc.poll() is not None and not self._reader.is_alive():
                    raise BringupError(
                        f"{self.name} exited with code {self.proc.returncode}:\n{self.tail()}"
                    )
                if time.monotonic() >= deadline:
                    return False
                self._changed.wait(0.2)
        return False

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        """SIGINT, then SIGKILL after ``timeout``; the exit code (negative: the signal)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._reader.join(5.0)
        self._log.close()
        return self.proc.returncode


class Monitor:
    """What the summary needs from the graph, collected on a node of this process."""

    def __init__(self, node: Any) -> None:
        from dadt_interfaces.msg import ModelUpdate
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        from dadt_ros.nodes.qos import model_update_qos

        self.node = node
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.status: dict[str, Any] = {}
        self.updates: list[Any] = []
        self.received = {"diagnostics": 0, "status": 0}
        self._changed = threading.Condition()
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 20)
        node.create_subscription(String, ADAPTATION_STATUS, self._on_status, latched)
        node.create_subscription(
            ModelUpdate, "/model_update", self._on_update, model_update_qos()
        )
        self._adapt = node.create_client(Trigger, "/dadt_adaptation/adapt")
        self._trigger = Trigger

    def _on_diagnostics(self, msg: Any) -> None:
        with self._changed:
            self.received["diagnostics"] += 1
            for status in msg.status:
                self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}
            self._changed.notify_all()

    def _on_status(self, msg: Any) -> None:
        with self._changed:
            self.received["status"] += 1
            self.status = json.loads(msg.data)
            self._changed.notify_all()

    def _on_update(self, msg: Any) -> None:
        with self._changed:
            self.updates.append(msg)
            self._changed.notify_all()

    def values(self, name_prefix: str) -> dict[str, str]:
        with self._changed:
            return next((v for n, v in self.diagnostics.items() if n.startswith(name_prefix)), {})

    def wait_until(self, predicate: Callable[[], bool], timeout: float, stop: threading.Event):
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate():
                if stop.is_set() or time.monotonic() >= deadline:
                    return False
                self._changed.wait(0.2)
        return True

    def wait_fresh(self, kind: str, count: int, stop: threading.Event) -> bool:
        """Wait for ``count`` more ``diagnostics`` or ``status`` messages (state after now)."""
        with self._changed:
            target = self.received[kind] + count
        return self.wait_until(lambda: self.received[kind] >= target, FRESH_TIMEOUT_S, stop)

    def request_adaptation(self, timeout: float = 10.0) -> tuple[bool, str]:
        if not self._adapt.wait_for_service(timeout_sec=timeout):
            return False, "the adaptation node offers no ~/adapt service"
        future = self._adapt.call_async(self._trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not future.done():
            return False, "~/adapt did not answer"
        return future.result().success, future.result().message


@dataclass
class BringupSummary:
    bag: Path
    work_dir: Path
    interrupted: bool = False
    replayed: str = ""
    inference: dict[str, str] = field(default_factory=dict)
    swaps: list[str] = field(default_factory=list)
    adaptation: dict[str, Any] = field(default_factory=dict)
    updates_received: int = 0
    ap_lines: list[str] = field(default_factory=list)
    rendered: str = ""
    recorded: str = ""
    exits: dict[str, int] = field(default_factory=dict)

    def format(self) -> str:
        inf = self.inference
        lines = [
            f"bringup summary{' (interrupted)' if self.interrupted else ''}: {self.bag}",
            f"  replay: {self.replayed or 'did not run'}",
            f"  inference: {inf.get('processed', '?')} frames processed, "
            f"{inf.get('skipped', '?')} skipped, {inf.get('rejected', '?')} rejected, "
            f"latency p50 {inf.get('latency_p50_ms', '?')} ms, serving "
            f"{inf.get('model_version', '?')}",
            f"  model updates: {self.updates_received} published, "
            f"{inf.get('updates_accepted', '?')} applied, {inf.get('updates_refused', '?')} "
            f"refused by the detector",
        ]
        lines += [f"    {swap}" for swap in self.swaps]
        if self.adaptation:
            runs = self.adaptation.get("runs", {})
            lines.append(
                f"  adaptation: {self.adaptation.get('buffer_size', '?')} frames buffered; runs "
                + ", ".join(f"{n} {k}" for k, n in runs.items())
            )
        lines += [f"  {line}" for line in self.ap_lines]
        if self.recorded:
            lines.append(f"  recorded: {self.recorded}")
        if self.rendered:
            lines.append(f"  rendered: {self.rendered}")
        lines.append(f"  logs: {self.work_dir / 'logs'}")
        lines.append("  exits: " + ", ".join(f"{k} {v}" for k, v in self.exits.items()))
        return "\n".join(lines)


def _node_argv(module: str, params: list[Path], overrides: dict[str, Any]) -> list[str]:
    argv = [sys.executable, "-m", f"dadt_ros.nodes.{module}", "--ros-args"]
    for path in params:
        argv += ["--params-file", str(path)]
    for name, value in overrides.items():
        argv += ["-p", f"{name}:={value}"]
    return argv


def _params_files(name: str, user: Path | None) -> list[Path]:
    shipped = CONFIG_DIR / f"{name}.yaml"
    return [p for p in (shipped if shipped.is_file() else None, user) if p is not None]


def _swap_lines(inference: Child) -> list[str]:
    """Model changes as the detector logged them: validation time and the frame gap."""
    gaps = {
        m.group(1): f"{m.group(2)} ms between the last frame on the old model and the first on it"
        for m in inference.matches(r"first frame on model (\S+): ([\d.]+) ms")
    }
    return [
        f"swap {m.group(1)} -> {m.group(2)}: validated in {m.group(3)} ms, "
        + gaps.get(m.group(2), "no frame ran on it before the end")
        for m in inference.matches(r"swapped model (\S+) -> (\S+) \(validated in (\d+) ms\)")
    ]


def _held_out_ap(
    summary: BringupSummary, options: argparse.Namespace, base: Path, monitor: Monitor
) -> None:
    """AP of the base model and of the last published one on the held-out frames."""
    from dadt_ros.dadt.tuner import validation_score
    from dadt_ros.models.checkpoint import load_checkpoint
    from dadt_ros.runtime.adaptation import AdaptationBuffer, is_held_out, split_ring_column

    status = monitor.status
    fraction = float(status.get("val_fraction", 0.2))
    metric = str(status.get("metric", "kitti"))
    buffer_dir = summary.work_dir / "buffer"
    if options.adapt and buffer_dir.is_dir():
        frames = AdaptationBuffer(buffer_dir, capacity=10**9).held_out_frames(fraction)
        where = "held-out frames the adaptation gate validated on"
    else:
        from dadt_ros.data.bags import read_bag

        frames = [
            split_ring_column(f)
            for i, f in enumerate(read_bag(summary.bag))
            if is_held_out(i, fraction)
        ]
        where = "held-out frames of the bag"
    labelled = [f for f in frames if len(f.boxes)]
    if not labelled:
        summary.ap_lines.append(f"AP: no labelled {where} to evaluate on")
        return
    name = "moderate 3D AP R40" if metric == "kitti" else "LEVEL_1 AP"
    summary.ap_lines.append(f"AP ({metric} {name}, mean over classes; {len(labelled)} {where}):")
    models = [("before", base, "base")]
    if monitor.updates:
        last = monitor.updates[-1]
        path = summary.work_dir / f"{last.version}.pt"
        path.write_bytes(bytes(last.weights))
        models.append(("after", path, last.version))
    for label, path, version in models:
        model, _ = load_checkpoint(path)
        score = validation_score(model, labelled, metric)
        summary.ap_lines.append(f"  {label:6s} {score:6.2f}  ({version}: {path})")
    if len(models) == 1:
        summary.ap_lines.append("  after: no model update was published")


def _render(bag: Path, out: Path) -> str:
    from dadt_ros.commands.render import handler

    handler(
        argparse.Namespace(
            bag=bag,
            out=out,
            every=1,
            range_m=50.0,
            colour_by="height",
            points_topic="/points",
            labels_topic="/labels",
            detections_topic="/detections",
            max_frames=None,
        )
    )
    return f"{len(list(out.glob('*.png')))} PNGs in {out}"


class Bringup:
    """One ``dadt bringup``: :meth:`run` starts, replays, waits, stops and reports."""

    def __init__(self, options: argparse.Namespace) -> None:
        from dadt_ros.data.bags import bag_info

        self.options = options
        self.bag = Path(options.bag) if options.bag else default_bag()
        self.info = bag_info(self.bag)
        if "/points" not in self.info["topics"]:
            raise BringupError(
                f"{self.bag} has no /points topic (topics: {sorted(self.info['topics'])})"
            )
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        self.work_dir = Path(options.work_dir or cache_dir() / "bringup" / stamp).expanduser()
        self.work_dir.mkdir(parents=True, exist_ok=True)
        self.env = network_env()
        self.record_to = Path(options.record) if options.record else None
        if options.render and self.record_to is None:
            self.record_to = self.work_dir / "run.mcap"  # what the pictures are drawn from
        self.common: dict[str, Any] = {"qos": "reliable"}  # the replay publishes reliably
        if options.checkpoint:
            self.common["checkpoint"] = Path(options.checkpoint).resolve()
        self.summary = BringupSummary(self.bag, self.work_dir)
        self.children: dict[str, Child] = {}
        self.stop = threading.Event()

    def run(self) -> int:
        """Everything, then the summary; 0 when every child exited cleanly."""
        # The monitor node of this process uses the children's network settings too.
        os.environ.update({k: v for k, v in self.env.items() if k not in os.environ})
        with stop_on_signals(self.stop), ros_node("dadt_bringup_monitor") as node:
            self.monitor = Monitor(node)
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            spinner = threading.Thread(target=executor.spin, name="monitor", daemon=True)
            spinner.start()
            try:
                self._start_nodes()
                self._replay()
                if self.options.adapt and not self.stop.is_set():
                    self._finish_adaptation()
                # Diagnostics sent after the last frame (one message from each node).
                self.monitor.wait_fresh("diagnostics", 1 + int(self.options.adapt), self.stop)
            finally:
                self._stop_children()
                executor.shutdown(timeout_sec=1.0)
                spinner.join(2.0)
            self._outputs()
        print(self.summary.format(), flush=True)
        failed = {name: code for name, code in self.summary.exits.items() if code != 0}
        if failed:
            print(f"bringup: children did not exit cleanly: {failed}", file=sys.stderr)
            return 1
        return 0

    def _spawn(self, name: str, argv: list[str], ready: str) -> Child:
        child = Child(name, argv, self.env, self.work_dir / "logs" / f"{name}.log", ready)
        self.children[name] = child
        return child

    def _start_nodes(self) -> None:
        params = self.options.params
        self._spawn(
            "inference",
            _node_argv("inference_node", _params_files("inference_node", params), self.common),
            r"ready: serving",
        )
        if self.options.adapt:
            overrides = {**self.common, "buffer_dir": self.work_dir / "buffer"}
            self._spawn(
                "adaptation",
                _node_argv("adaptation_node", _params_files("adaptation_node", params), overrides),
                r"ready:",
            )
        if self.record_to is not None:
            topics = ["/points", "/detections"]
            topics += ["/labels"] if "/labels" in self.info["topics"] else []
            keep = ["--overwrite"] if self.options.record is None else []
            self._spawn(
                "recorder",
                [sys.executable, "-m", "dadt_ros.nodes.recorder", "--out", str(self.record_to)]
                + [*keep, "--topics", *topics],
                r"recording",
            )
        timeout = self.options.ready_timeout
        for name, child in self.children.items():
            if (
                not child.wait_for(child.ready_pattern, timeout, self.stop)
                and not self.stop.is_set()
            ):
                raise BringupError(f"{name} not ready after {timeout:g} s:\n{child.tail()}")

    def _replay(self) -> None:
        if self.stop.is_set():
            return
        # Every reader of a topic must be matched before the first message goes out: the clouds
        # are reliable but volatile, so a late match would lose the first frames.
        label_readers = int(self.options.adapt) + int(self.record_to is not None)
        readers = {"/points": 1 + label_readers}
        if "/labels" in self.info["topics"] and label_readers:
            readers["/labels"] = label_readers
        waits = [arg for t, n in readers.items() for arg in ("--wait-topic", f"{t}={n}")]
        replay = self._spawn(
            "replay",
            [sys.executable, "-m", "dadt_ros.nodes.replay", str(self.bag)]
            + ["--rate", str(self.options.rate), "--topics", *readers, *waits]
            + ["--wait-timeout", str(self.options.ready_timeout)],
            r"^replaying ",
        )
        if replay.wait_for(replay.ready_pattern, self.options.ready_timeout, self.stop):
            clouds = self.info["topics"]["/points"]["count"]
            print(
                f"replaying {self.bag} ({clouds} clouds) at rate {self.options.rate:g}; "
                f"logs in {self.work_dir / 'logs'}",
                flush=True,
            )
        while replay.code is None and not self.stop.wait(0.2):
            pass
        self.summary.exits["replay"] = replay.stop()
        replayed = replay.matches(r"replayed .*")
        self.summary.replayed = replayed[-1].group(0) if replayed else replay.tail(1)

    def _finish_adaptation(self) -> None:
        """Wait for a run in progress; request one if the replay started none."""
        monitor, stop = self.monitor, self.stop
        monitor.wait_fresh("status", 1, stop)  # sent after the replay's last frame was stored
        runs = monitor.status.get("runs", {})
        if monitor.status.get("state") != "running" and not sum(runs.values()):
            success, message = monitor.request_adaptation()
            print(f"adaptation at the end of the bag: {message}", flush=True)
            if not success:
                return
            monitor.wait_until(
                lambda: (
                    monitor.status.get("state") == "running"
                    or sum(monitor.status.get("runs", {}).values()) > 0
                ),
                FRESH_TIMEOUT_S,
                stop,
            )
        if monitor.status.get("state") == "running":
            print("waiting for the adaptation run to finish", flush=True)
        timeout = self.options.adapt_timeout
        idle = monitor.wait_until(lambda: monitor.status.get("state") == "idle", timeout, stop)
        if not idle and not stop.is_set():
            print(f"the run did not finish within {timeout:g} s (--adapt-timeout); stopping it")

    def _stop_children(self) -> None:
        """SIGINT to each child still running, the recorder last (it keeps every detection)."""
        summary = self.summary
        summary.interrupted = self.stop.is_set()
        for name in ("replay", "adaptation", "inference", "recorder"):
            if name in self.children and name not in summary.exits:
                summary.exits[name] = self.children[name].stop()
        summary.inference = self.monitor.values("dadt_inference")
        summary.adaptation = dict(self.monitor.status)
        summary.updates_received = len(self.monitor.updates)
        if "inference" in self.children:
            summary.swaps = _swap_lines(self.children["inference"])

    def _outputs(self) -> None:
        """The recording, the pictures and (unless interrupted) the held-out AP."""
        summary = self.summary
        if self.record_to is not None and self.record_to.exists():
            summary.recorded = str(self.record_to)
            if self.options.render:
                summary.rendered = _render(self.record_to, Path(self.options.render))
        if summary.interrupted:
            return
        named = self.monitor.status.get("base_checkpoint") or self.common.get("checkpoint")
        if named:
            base = Path(named)
        else:
            from dadt_ros.models.pretrained import default_checkpoint_path

            base = default_checkpoint_path()
        _held_out_ap(summary, self.options, base, self.monitor)


def run_bringup(options: argparse.Namespace) -> int:
    """``dadt bringup`` as ``options`` say (see :mod:`dadt_ros.commands.bringup`)."""
    return Bringup(options).run()
