"""Two CPU processes under torchrun (gloo, 127.0.0.1) train a few steps; parameters must agree."""

import shutil
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import torch

WORKER = textwrap.dedent(
    """
    import sys
    import torch
    from dadt_ros.models import build_detector
    from dadt_ros.train import DetectionDataset, TrainConfig, Trainer
    from dadt_ros.train.distributed import cleanup_distributed, init_distributed
    from dadt_ros.train.synthetic import TINY_POINT_RANGE, synthetic_frames, tiny_model_config

    out = sys.argv[1]
    torch.set_num_threads(1)
    info = init_distributed(device="cpu")
    torch.manual_seed(100 + info.rank)  # different inits: DDP must broadcast rank 0's
    config = tiny_model_config("pillars")
    model = build_detector(config)
    frames = synthetic_frames(4, seed=2, x_range=(3, 23), y_range=(-10, 10), ground_points=2000)
    dataset = DetectionDataset(frames, TINY_POINT_RANGE, augment=None)
    trainer = Trainer(
        model, dataset, TrainConfig(epochs=2, batch_size=1, lr=1e-2), out,
        full_config={"model": config}, dist_info=info, progress=False,
    )
    seen = []
    trainer.compute_loss = lambda m, b: (seen.append(b["frame_ids"][0]), trainer.loss_fn(m, b))[1]
    trainer.fit()
    vector = torch.cat([p.detach().flatten() for p in model.parameters()])
    torch.save({"params": vector, "seen": seen, "steps": trainer.step}, f"{out}/rank{info.rank}.pt")
    cleanup_distributed()
    """
)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_ddp_keeps_parameters_in_sync(tmp_path: Path):
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    torchrun = shutil.which("torchrun", path=str(Path(sys.executable).parent))
    launcher = [torchrun] if torchrun else [sys.executable, "-m", "torch.distributed.run"]
    command = launcher + [
        "--nnodes=1",
        "--nproc-per-node=2",
        "--master-addr=127.0.0.1",
        f"--master-port={_free_port()}",
        str(script),
        str(tmp_path),
    ]
    result = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-3000:]
    rank0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    rank1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert rank0["steps"] == rank1["steps"] == 4  # 4 frames, 2 ranks, batch 1, 2 epochs
    torch.testing.assert_close(rank0["params"], rank1["params"], rtol=0, atol=1e-6)
    # each rank trained on its own shard of the data within an epoch
    assert not set(rank0["seen"][:2]) & set(rank1["seen"][:2])
    assert (tmp_path / "model_last.pt").exists()  # written once, by rank 0
