"""Inference latency when other work shares the cores: quiet, beside busy loops, beside a
finetune, for each way of choosing the thread count.

    .venv/bin/python -m benchmarks.contention [--seconds 20] [--modes auto,2,1]
        [--loads quiet,busy,finetune] [--frame FILE.bin] [--backend auto] [--json OUT.json]

Each cell starts a fresh process that loads the shipped model for serving (``dadt eval``'s
path), sets the threads as a command does (``auto``: up to every core, fewer while other work
uses them; a number: fixed) and times ``Detector.predict`` on one real KITTI frame for
``--seconds``. The loads run beside it:

- ``busy``: one plain busy loop per core (what a vehicle computer's other software can do);
- ``niced``: the same loops at nice 10, the adaptation worker's priority;
- ``finetune``: a real ``dadt finetune`` (vanilla, threads auto) on a few simulated frames.

Prints p50/p95/min per cell and the ratio of each loaded p50 to the quiet p50 of the same mode
(the issue's target: <= 2.5x under load). Run it on an otherwise idle machine, natively and with
``ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import harness

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
DADT = str(Path(PYTHON).with_name("dadt"))


def default_frame() -> Path | None:
    """A real 64-beam KITTI frame from the shared data, when it is beside the checkout."""
    from dadt_ros.paths import shared_data_dir

    frame = shared_data_dir() / "kitti_object_sample" / "training" / "velodyne" / "000000.bin"
    return frame if frame.is_file() else None


def worker(mode: str, seconds: float, frame: str, backend: str) -> dict[str, object]:
    """One cell, in this process: load, warm up, time predict for ``seconds``."""
    from dadt_ros.compute.options import ComputeOptions, apply_compute_options
    from dadt_ros.compute.threads import current_governor, usable_cores
    from dadt_ros.models.serving import load_for_serving

    threads = 0 if mode == "auto" else int(mode)
    apply_compute_options(ComputeOptions(threads=threads), usable_cores())
    detector, _, plan = load_for_serving(None, backend)
    from dadt_ros.data.pointfiles import read_kitti_bin

    points = read_kitti_bin(frame)
    for _ in range(3):
        detector.predict([points])
    import torch

    times: list[float] = []
    used: dict[int, int] = {}  # threads -> frames run with that many
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        with harness.Stopwatch() as watch:
            detector.predict([points])
        times.append(watch.seconds)
        used[torch.get_num_threads()] = used.get(torch.get_num_threads(), 0) + 1
    governor = current_governor()
    summary = harness.summary_ms(times)
    return {
        "mode": mode,
        "frames": len(times),
        "p50_ms": summary["p50"],
        "p95_ms": summary["p95"],
        "min_ms": summary["min"],
        "engine": plan.summary(),
        "governor": governor.decision.reason if governor else None,
        "frames_by_threads": {str(k): v for k, v in sorted(used.items())},
    }


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("OMP_NUM_THREADS", None)  # the modes set the threads themselves
    env.setdefault("PYTHONPATH", str(REPO))
    return env


def start_load(load: str, workdir: Path) -> list[subprocess.Popen[bytes]]:
    """The processes of ``load`` (none for quiet), already running when this returns."""
    if load == "quiet":
        return []
    if load in ("busy", "niced"):
        from dadt_ros.compute.cpu import usable_cores

        # niced: at the adaptation worker's priority (compute.threads.WORKER_NICE)
        loop = "while True: pass" if load == "busy" else "import os; os.nice(10)\nwhile True: pass"
        return [subprocess.Popen([PYTHON, "-c", loop]) for _ in range(usable_cores())]
    if load == "finetune":
        simulated_frame(workdir)
        command = [
            DADT,
            "finetune",
            "--data",
            str(workdir / "sim"),
            "--method",
            "vanilla",
            "--steps",
        ]
        command += ["100000", "--no-progress", "--no-gate", "--out", str(workdir / "ft.pt")]
        process = subprocess.Popen(
            command, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        time.sleep(20.0)  # past start-up and the first steps
        if process.poll() is not None:
            raise RuntimeError(f"the finetune load exited ({process.returncode}): {command}")
        return [process]
    raise ValueError(f"unknown load {load!r}")


def simulated_frame(workdir: Path) -> str:
    """A simulated HDL-64E frame, where the shared KITTI data is absent."""
    data = workdir / "sim"
    if not data.is_dir():
        subprocess.run(
            [DADT, "simulate", "--sensor", "hdl64", "--frames", "8", "--seed", "0"]
            + ["--out", str(data)],
            check=True,
            env=_env(),
            stdout=subprocess.DEVNULL,
        )
    return str(sorted((data / "training" / "velodyne").glob("*.bin"))[0])


def run_cell(mode: str, load: str, seconds: float, frame: str, workdir: Path, backend: str) -> dict:
    processes = start_load(load, workdir)
    try:
        command = [PYTHON, "-m", "benchmarks.contention", "--worker", mode]
        command += ["--seconds", str(seconds), "--frame", frame, "--backend", backend]
        out = subprocess.run(
            command, cwd=REPO, env=_env(), capture_output=True, text=True, check=True
        )
        cell = json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        for process in processes:
            process.terminate()
        for process in processes:
            process.wait(timeout=30)
    cell["load"] = load
    return cell


def main() -> int:
    parser = harness.parser(__doc__)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--modes", default="auto,2,1")
    parser.add_argument("--loads", default="quiet,busy,finetune")
    parser.add_argument("--frame", default=None)
    parser.add_argument("--backend", default="auto", help="dense engine (as dadt eval --backend)")
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.seconds, args.frame, args.backend)))
        return 0
    print(harness.cpu_line())
    cells = []
    with tempfile.TemporaryDirectory() as tmp:
        real = args.frame or default_frame()
        frame = str(real) if real else simulated_frame(Path(tmp))
        print(f"frame: {frame}; {args.seconds:.0f} s a cell")
        for load in args.loads.split(","):
            for mode in args.modes.split(","):
                cell = run_cell(mode, load, args.seconds, frame, Path(tmp), args.backend)
                cells.append(cell)
                print(
                    f"{load:9s} threads {mode:5s} p50 {cell['p50_ms']:7.0f} ms  "
                    f"p95 {cell['p95_ms']:7.0f}  min {cell['min_ms']:5.0f}  "
                    f"frames {cell['frames']:4d}  by threads {cell['frames_by_threads']}  "
                    f"{cell['governor'] or ''}",
                    flush=True,
                )
    quiet = {c["mode"]: c["p50_ms"] for c in cells if c["load"] == "quiet"}
    for cell in cells:
        base = quiet.get(cell["mode"])
        cell["vs_quiet"] = None if not base else cell["p50_ms"] / base
    print("\nloaded p50 / quiet p50 of the same mode (target <= 2.5):")
    for cell in cells:
        if cell["load"] != "quiet" and cell["vs_quiet"] is not None:
            print(f"  {cell['load']:9s} threads {cell['mode']:5s} {cell['vs_quiet']:5.1f}x")
    harness.write_json(args.json, {"cells": cells})
    return 0


if __name__ == "__main__":
    sys.exit(main())
