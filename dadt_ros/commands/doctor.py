"""``dadt doctor``: what this machine can do (CPU, GPU, spconv's build), what dadt_ros would choose
on it (device, precision, engine, threads) and why, and how fast the shipped model runs here."""

from __future__ import annotations

import argparse
import json
import sys
import time

from dadt_ros.compute.options import add_compute_arguments


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "doctor",
        help="CPU/GPU features, the device/precision/engine/threads chosen here, and a latency",
        description="Print the CPU's capability as PyTorch sees it (native bf16: AVX-512 BF16 or "
        "AMX), the GPUs torch sees and whether spconv is a CUDA build, the device, precision, "
        "dense-layer engine and threads dadt_ros picks on it and why, then time the shipped "
        "model on a simulated 64-beam frame for --seconds.",
    )
    add_compute_arguments(parser)
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to time inference")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=handler)


def simulated_frame():
    """A 64-beam street scan (HDL-64E at KITTI's height) from the simulator: no data needed."""
    from dadt_ros.sim.engine import simulate

    return next(iter(simulate("hdl64", 1, seed=0))).points


def measure(model, points, seconds: float) -> dict[str, float]:
    import numpy as np

    model.predict([points])  # warm-up
    times = []
    deadline = time.perf_counter() + max(seconds, 0.0)
    while not times or time.perf_counter() < deadline:
        start = time.perf_counter()
        model.predict([points])
        times.append(time.perf_counter() - start)
    values = 1e3 * np.asarray(times)
    return {
        "frames": len(times),
        "p50_ms": float(np.percentile(values, 50)),
        "p95_ms": float(np.percentile(values, 95)),
        "min_ms": float(values.min()),
    }


def report(args: argparse.Namespace) -> dict:
    import torch

    from dadt_ros.compute.cpu import probe_cpu
    from dadt_ros.compute.device import current_device, probe_devices
    from dadt_ros.compute.onnx_dense import onnxruntime_available
    from dadt_ros.compute.threads import inference_threads, worker_threads
    from dadt_ros.models.serving import load_for_serving

    features = probe_cpu()
    device = current_device()  # --device, resolved by dadt_ros.cli before this runs
    model, meta, plan = load_for_serving(None)
    points = simulated_frame()
    return {
        "cpu": features.as_dict(),
        "torch": torch.__version__,
        "gpu": probe_devices().as_dict(),
        "device": {"chosen": device.device, "requested": device.requested, "reason": device.reason},
        "onnxruntime": onnxruntime_available(),
        "threads": {
            "this_process": torch.get_num_threads(),
            "inference_node_default": inference_threads(),
            "adaptation_worker_default": worker_threads(),
        },
        "precision": {"chosen": model.precision.precision, "reason": model.precision.reason},
        "serving": plan.as_dict(),
        "model": {"sensor": meta.sensor, "weights_sha256": meta.weights_sha256[:12]},
        "frame_points": int(len(points)),
        "latency": measure(model, points, args.seconds),
    }


def handler(args: argparse.Namespace) -> int:
    result = report(args)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    cpu, latency = result["cpu"], result["latency"]
    lines = [
        f"cpu: {cpu['model_name']}, {cpu['cores']} usable cores",
        f"  torch capability {cpu['capability']}; AVX-512 BF16 {cpu['avx512_bf16']}, "
        f"AMX {cpu['amx_tile']}"
        + (f"; oneDNN capped at {cpu['onednn_max_isa']}" if cpu["onednn_max_isa"] else ""),
        f"  native bf16: {'yes' if cpu['native_bf16'] else 'no'}",
        f"torch {result['torch']}; onnxruntime {'installed' if result['onnxruntime'] else 'absent'}",
        gpu_line(result["gpu"]),
        f"device: {result['device']['chosen']} ({result['device']['reason']})",
        f"precision: {result['precision']['chosen']} ({result['precision']['reason']})",
        f"serving: {serving_line(result['serving'])}",
        "threads: this command {this_process}; inference node {inference_node_default}; "
        "adaptation worker beside it {adaptation_worker_default}".format(**result["threads"]),
        f"shipped model ({result['model']['sensor']}, {result['model']['weights_sha256']}) on a "
        f"simulated {result['frame_points']}-point frame: p50 {latency['p50_ms']:.0f} ms, "
        f"p95 {latency['p95_ms']:.0f} ms, min {latency['min_ms']:.0f} ms over "
        f"{latency['frames']} frames",
    ]
    print("\n".join(lines))
    sys.stdout.flush()
    return 0


def gpu_line(gpu: dict) -> str:
    cuda = f"CUDA {gpu['torch_cuda']}" if gpu["torch_cuda"] else "a CPU build"
    gpus = ", ".join(gpu["gpus"]) or "none"
    return f"gpu: torch is {cuda}; GPUs seen: {gpus}; spconv: {gpu['spconv_note']}"


def serving_line(plan: dict) -> str:
    layout = ""
    if plan["backend"] == "torch":
        layout = ", channels-last" if plan["channels_last"] else ", NCHW"
    where = f" on {plan['device']}" if plan.get("device", "cpu") != "cpu" else ""
    return f"{plan['backend']} {plan['precision']}{layout}{where} ({plan['reason']})"
