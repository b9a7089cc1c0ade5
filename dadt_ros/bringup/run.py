"""One ``dadt bringup``: the inference node, the adaptation node, a bag replay (and optionally
the recorder) as separate processes on one graph, then a summary.

Ctrl-C reaches only this process, which stops each child with SIGINT (replay first, the recorder
last so it keeps every detection). Readiness, swaps and counts come from the graph and the
topics (:mod:`~dadt_ros.bringup.graph`), never from the children's log text.
"""

from __future__ import annotations

import json
import os
import sys
import threading
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rclpy.executors import SingleThreadedExecutor

from dadt_ros.bringup.graph import (
    ADAPTATION,
    FRESH_TIMEOUT_S,
    INFERENCE,
    RECORDER,
    REPLAY,
    Endpoints,
    Monitor,
    matched,
    missing_endpoints,
)
from dadt_ros.bringup.processes import Child, network_env, node_argv
from dadt_ros.bringup.summary import BringupSummary
from dadt_ros.nodes.lifecycle import ros_node, stop_on_signals
from dadt_ros.paths import cache_dir, config_dir, share_dir

if TYPE_CHECKING:
    from dadt_ros.eval.before_after import HeldOut

SAMPLE_BAG = ("hdl64", 60, 7)  # sensor, frames, seed of the bag made when bags/ has none


class BringupError(ValueError):
    """A child that failed to start or a bag that cannot be used."""


@dataclass
class BringupOptions:
    """What one ``dadt bringup`` runs (its options; paths checked by the command)."""

    bag: Path | None = None  # None: the sample under bags/, else a simulated one
    # Labelled frames the nodes never receive, scored before and after: the test that the
    # adaptation helps on data neither its training nor its gate saw.
    test_bag: Path | None = None
    rate: float = 1.0
    adapt: bool = True
    record: Path | None = None
    render: Path | None = None
    params: Path | None = None
    checkpoint: Path | None = None
    work_dir: Path | None = None
    adapt_timeout: float = 1800.0
    ready_timeout: float = 120.0


def default_bag() -> Path:
    """The bundled sample bag under ``bags/``, else a simulated one made once in the cache."""
    bags = share_dir() / "bags"
    bundled = sorted(
        p
        for p in bags.glob("*")
        if p.suffix in (".mcap", ".db3") or (p / "metadata.yaml").is_file()
    )
    if bundled:
        return bundled[0]
    sensor, frames, seed = SAMPLE_BAG
    path = cache_dir() / "bags" / f"sim_{sensor}_{frames}_seed{seed}.mcap"
    if not path.exists():
        from dadt_ros.data.bags import write_bag
        from dadt_ros.sim import simulate

        print(f"no bag under {bags}; simulating {frames} {sensor} frames to {path}")
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bag(path, simulate(sensor, frames, seed=seed))
    return path


def _params_files(name: str, user: Path | None) -> list[Path]:
    shipped = config_dir() / f"{name}.yaml"
    return [p for p in (shipped if shipped.is_file() else None, user) if p is not None]


class Bringup:
    """:meth:`run` starts, replays, waits, stops and reports."""

    def __init__(self, options: BringupOptions) -> None:
        from dadt_ros.data.bags import bag_info

        self.options = options
        self.bag = Path(options.bag) if options.bag else default_bag()
        self.info = bag_info(self.bag)
        if "/points" not in self.info["topics"]:
            raise BringupError(
                f"{self.bag} has no /points topic (topics: {sorted(self.info['topics'])})"
            )
        if options.test_bag is not None:
            test_topics = bag_info(Path(options.test_bag))["topics"]
            if "/labels" not in test_topics:
                raise BringupError(f"--test-bag {options.test_bag} has no /labels topic")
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

    def _spawn(self, name: str, argv: list[str]) -> Child:
        child = Child(name, argv, self.env, self.work_dir / "logs" / f"{name}.log")
        self.children[name] = child
        return child

    def _wait_ready(self, name: str, wanted: Endpoints) -> None:
        """Until ``wanted`` is on the graph; BringupError when the child exits or times out."""
        child, node, timeout = self.children[name], self.monitor.node, self.options.ready_timeout
        ready = self.monitor.wait_for_graph(
            lambda: not missing_endpoints(node, wanted),
            timeout,
            self.stop,
            alive=lambda: child.code is None,
        )
        if ready or self.stop.is_set():
            return
        if child.code is not None:
            raise BringupError(f"{name} exited with code {child.code}:\n{child.tail()}")
        missing = ", ".join(missing_endpoints(node, wanted))
        raise BringupError(f"{name} not ready after {timeout:g} s (no {missing}):\n{child.tail()}")

    def _start_nodes(self) -> None:
        params = self.options.params
        wanted = {"inference": INFERENCE}
        self._spawn(
            "inference",
            node_argv("inference_node", _params_files("inference_node", params), self.common),
        )
        if self.options.adapt:
            overrides = {**self.common, "buffer_dir": self.work_dir / "buffer"}
            self._spawn(
                "adaptation",
                node_argv("adaptation_node", _params_files("adaptation_node", params), overrides),
            )
            wanted["adaptation"] = ADAPTATION
        if self.record_to is not None:
            topics = ["/points", "/dadt/detections"]
            topics += ["/labels"] if "/labels" in self.info["topics"] else []
            keep = ["--overwrite"] if self.options.record is None else []
            self._spawn(
                "recorder",
                [sys.executable, "-m", "dadt_ros.commands.record", "--out", str(self.record_to)]
                + [*keep, "--topics", *topics],
            )
            wanted["recorder"] = RECORDER
        for name, endpoints in wanted.items():
            self._wait_ready(name, endpoints)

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
        summary_file = self.work_dir / "replay.json"
        summary_file.unlink(missing_ok=True)
        replay = self._spawn(
            "replay",
            [sys.executable, "-m", "dadt_ros.commands.replay", str(self.bag)]
            # Reliable whatever the bag offers: the nodes subscribe reliably (self.common).
            + ["--rate", str(self.options.rate), "--qos", "reliable", "--topics", *readers]
            + [*waits, "--wait-timeout", str(self.options.ready_timeout)]
            + ["--summary-json", str(summary_file)],
        )
        self._wait_ready("replay", REPLAY)
        node = self.monitor.node
        if self.monitor.wait_for_graph(
            lambda: matched(node, readers),
            self.options.ready_timeout,
            self.stop,
            alive=lambda: replay.code is None,
        ):
            clouds = self.info["topics"]["/points"]["count"]
            print(
                f"replaying {self.bag} ({clouds} clouds) at rate {self.options.rate:g}; "
                f"logs in {self.work_dir / 'logs'}",
                flush=True,
            )
        while replay.code is None and not self.stop.wait(0.2):
            pass
        self.summary.exits["replay"] = replay.stop()
        if summary_file.is_file():
            from dadt_ros.nodes.replay import ReplaySummary

            replayed = ReplaySummary(**json.loads(summary_file.read_text(encoding="utf-8")))
            self.summary.replayed = replayed.format().splitlines()[0]
        else:
            self.summary.replayed = f"exited with code {replay.code}: {replay.tail(1)}"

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
        summary.inference = self.monitor.values(INFERENCE.name)
        summary.adaptation = dict(self.monitor.status)
        summary.updates_received = len(self.monitor.updates)

    def _outputs(self) -> None:
        """The recording, the pictures and (unless interrupted) the held-out AP."""
        summary = self.summary
        if self.record_to is not None and self.record_to.exists():
            summary.recorded = str(self.record_to)
            if self.options.render:
                from dadt_ros.render import render_bag

                written, _ = render_bag(self.record_to, Path(self.options.render))
                summary.rendered = f"{written} PNGs in {self.options.render}"
        if summary.interrupted:
            return
        named = self.monitor.status.get("base_checkpoint") or self.common.get("checkpoint")
        if named:
            base = Path(named)
        else:
            from dadt_ros.models.pretrained import default_checkpoint_path

            base = default_checkpoint_path()
        summary.ap_lines = self._held_out_ap(base)

    def _held_out(self, fraction: float) -> HeldOut:
        """The frames the adaptation gate validated on (named in its buffer), or with
        ``--no-adapt`` the bag's frames the same rule would hold out."""
        from dadt_ros.eval.before_after import HeldOut
        from dadt_ros.runtime.adaptation.held_out import (
            AdaptationBuffer,
            is_held_out,
            split_ring_column,
        )

        buffer_dir = self.work_dir / "buffer"
        if self.options.adapt and buffer_dir.is_dir():
            frames = AdaptationBuffer(buffer_dir, capacity=10**9).held_out_frames(fraction)
            return HeldOut(frames, "held-out frames the adaptation gate validated on")
        from dadt_ros.data.bags import read_bag

        frames = [
            split_ring_column(f)
            for i, f in enumerate(read_bag(self.bag))
            if is_held_out(i, fraction)
        ]
        return HeldOut(frames, "held-out frames of the bag")

    def _test_frames(self) -> HeldOut:
        """Every frame of ``--test-bag``: no node received them."""
        from dadt_ros.data.bags import read_bag
        from dadt_ros.eval.before_after import HeldOut
        from dadt_ros.runtime.adaptation.held_out import split_ring_column

        assert self.options.test_bag is not None
        frames = [split_ring_column(f) for f in read_bag(self.options.test_bag)]
        for frame in frames:  # named by stamp, as the adaptation node names what it buffers
            if frame.stamp_ns:
                frame.frame_id = str(frame.stamp_ns)
        return HeldOut(frames, "frames of the test bag, which no node received")

    def _held_out_ap(self, base: Path) -> list[str]:
        """AP lines of the base model and of the last published one on the held-out frames,
        then on the test bag's frames when there is one."""
        status = self.monitor.status
        metric = str(status.get("metric", "kitti"))
        models = [("before", "base", base)]
        if self.monitor.updates:
            last = self.monitor.updates[-1]
            path = self.work_dir / f"{last.version}.pt"
            path.write_bytes(bytes(last.weights))
            models.append(("after", last.version, path))
        splits = [self._held_out(float(status.get("val_fraction", 0.2)))]
        if self.options.test_bag is not None:
            splits.append(self._test_frames())
        lines = []
        for split in splits:
            lines += _ap_lines(models, split.labelled(), metric)
        return lines


def _ap_lines(models: list[tuple[str, str, Path]], held_out: HeldOut, metric: str) -> list[str]:
    """One heading naming the frames, then one line per model (or why there is none)."""
    from dadt_ros.eval.before_after import held_out_scores

    if not held_out.frames:
        return [f"AP: no labelled {held_out.where} to evaluate on"]
    name = "moderate 3D AP R40" if metric == "kitti" else "LEVEL_1 AP"
    lines = [
        f"AP ({metric} {name}, mean over classes; {len(held_out.frames)} {held_out.where}: "
        f"{', '.join(held_out.names)}):"
    ]
    for score in held_out_scores(models, held_out, metric):
        lines.append(
            f"  {score.label:6s} {score.score:6.2f}  ({score.version}: {score.checkpoint})"
        )
    if len(models) == 1:
        lines.append("  after: no model update was published")
    return lines


def run_bringup(options: BringupOptions) -> int:
    """``dadt bringup`` as ``options`` say."""
    return Bringup(options).run()
