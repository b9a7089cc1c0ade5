"""Stand-ins for :func:`dadt_ros.dadt.tuner.finetune` and the base-model scorer, imported by the
adaptation worker process in ``adaptation/test_adaptation_manager.py`` (by ``module:function``
name).

Each writes a trainer-style ``log.csv`` (the manager reads progress and grad norms from it) and
returns a result whose checkpoint is a copy of the initial one.
"""

from __future__ import annotations

import atexit
import csv
import os
import shutil
import time
from pathlib import Path

from dadt_ros.dadt.tuner import FinetuneResult

BASE_AP = 50.0
FIELDS = ["kind", "epoch", "step", "lr", "seconds", "grad_norm", "loss"]


def _log(out_dir: Path, steps: int, grad_norm: float) -> None:
    folder = out_dir / "trainer"
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / "log.csv").open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        for step in range(1, steps + 1):
            writer.writerow(
                {
                    "kind": "step",
                    "epoch": 1,
                    "step": step,
                    "lr": 1e-3,
                    "seconds": 0.01,
                    "grad_norm": grad_norm,
                    "loss": 1.0,
                }
            )
        file.flush()
        os.fsync(file.fileno())


def _result(init, out_dir, config, val_score: float) -> FinetuneResult:
    out_dir = Path(out_dir)
    _log(out_dir, config.steps, grad_norm=3.0)
    best = out_dir / "best.pt"
    shutil.copyfile(init, best)
    return FinetuneResult(best, config.steps, val_score, [], 0.1, 1.0, 1.0, 0.0)


def better(init, frames, config, out_dir, *, val_frames=None, progress=True) -> FinetuneResult:
    assert frames and val_frames, "the worker must pass training and held-out frames"
    return _result(init, out_dir, config, BASE_AP + 10.0)


def scores_its_start(init, frames, config, out_dir, *, val_frames=None, progress=True):
    """A run that scored the base itself (head kept): the worker must not score it again."""
    result = _result(init, out_dir, config, BASE_AP + 10.0)
    result.start_val_score, result.start_is_init = BASE_AP - 5.0, True
    return result


def worse(init, frames, config, out_dir, *, val_frames=None, progress=True) -> FinetuneResult:
    return _result(init, out_dir, config, BASE_AP - 20.0)


def non_finite(init, frames, config, out_dir, *, val_frames=None, progress=True):
    _log(Path(out_dir), 2, grad_norm=5.0)
    raise FloatingPointError("non-finite loss at step 3: {'loss': nan}")


def exploding(init, frames, config, out_dir, *, val_frames=None, progress=True):
    """Logs a huge gradient norm, then keeps 'training' until the manager stops it."""
    _log(Path(out_dir), 3, grad_norm=3.0e9)
    time.sleep(120.0)
    return _result(init, out_dir, config, BASE_AP + 10.0)


def slow(init, frames, config, out_dir, *, val_frames=None, progress=True):
    _log(Path(out_dir), 1, grad_norm=3.0)
    time.sleep(120.0)
    return _result(init, out_dir, config, BASE_AP + 10.0)


def broken(init, frames, config, out_dir, *, val_frames=None, progress=True):
    raise RuntimeError("the tuner fell over")


def base_score(checkpoint, frames, metric) -> float:
    assert frames, "the base model must be scored on the held-out frames"
    return BASE_AP


def exits_nonzero(init, frames, config, out_dir, *, val_frames=None, progress=True):
    """The worker process dies mid-run with exit code 7, as a crash in native code would."""
    _log(Path(out_dir), 1, grad_norm=3.0)
    os._exit(7)


def _published_name(out_dir) -> Path:
    """The checkpoint the worker writes after training: ``<run dir>/<version>.pt``."""
    run_dir = Path(out_dir).parent
    return run_dir / f"{run_dir.name}.pt"


def exits_nonzero_after_result(init, frames, config, out_dir, *, val_frames=None, progress=True):
    """Trains well, then the worker exits 9 after writing its result (an at-exit failure)."""
    atexit.register(os._exit, 9)
    return better(init, frames, config, out_dir, val_frames=val_frames)


def truncates_checkpoint(init, frames, config, out_dir, *, val_frames=None, progress=True):
    """Trains well; after the worker has reported, its checkpoint is cut to half (a disk
    fault or another writer), and the worker exits 0."""
    target = _published_name(out_dir)

    def cut() -> None:
        data = target.read_bytes()
        target.write_bytes(data[: len(data) // 2])

    atexit.register(cut)
    return better(init, frames, config, out_dir, val_frames=val_frames)
