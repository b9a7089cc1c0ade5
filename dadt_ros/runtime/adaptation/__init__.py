"""Online adaptation without ROS: training runs in a worker process, and the gate that decides
whether their weights are published.

A run trains on a snapshot of the :class:`AdaptationBuffer` (hard links to the frames' files, so
frames evicted meanwhile stay readable) in a child process (:mod:`adaptation_worker
<dadt_ros.runtime.adaptation_worker>`) that limits its threads, lowers its priority and dies with
its parent, so the node's callbacks never wait for it and a detector on the same cores keeps its
rate. The parent watches the trainer's ``log.csv`` for progress and exploding gradient norms, and
applies :func:`validation_gate` to what the worker reports.

Held-out frames are chosen by buffer sequence number, not per run, so a frame that validated one
run is never trained on by a later one, and a new model and its parent are compared on the same
frames. The manager keeps its state (run counter, published chain, counts) in ``state.json`` so a
node restarted after kill -9 carries on where it was.

The modules, one job each: :mod:`~.config` (the settings), :mod:`~.gate` (publish or not),
:mod:`~.held_out` (the held-out split, the ring column, the buffer snapshot), :mod:`~.labels`
(label checks), :mod:`~.training_log` (the trainer's log), :mod:`~.files` (file names and
writers) and :mod:`~.manager` (the runs). This module only gathers their public names.
"""

from dadt_ros.runtime.adaptation.config import AdaptationConfig, AdaptationError
from dadt_ros.runtime.adaptation.files import (
    JOB_FILE,
    OUTCOME_FILE,
    STATE_FILE,
    WORKER_LOG,
    file_sha256,
    write_json,
)
from dadt_ros.runtime.adaptation.gate import GateDecision, validation_gate
from dadt_ros.runtime.adaptation.held_out import (
    AdaptationBuffer,
    is_held_out,
    read_frames,
    split_ring_column,
    with_ring_column,
)
from dadt_ros.runtime.adaptation.labels import label_problem
from dadt_ros.runtime.adaptation.manager import (
    SCORER,
    STATUSES,
    TUNER,
    AdaptationManager,
    RunOutcome,
)
from dadt_ros.runtime.adaptation.training_log import (
    VALIDATIONS_FILE,
    TrainingLog,
    read_training_log,
)

__all__ = [
    "JOB_FILE",
    "OUTCOME_FILE",
    "SCORER",
    "STATE_FILE",
    "STATUSES",
    "TUNER",
    "VALIDATIONS_FILE",
    "WORKER_LOG",
    "AdaptationBuffer",
    "AdaptationConfig",
    "AdaptationError",
    "AdaptationManager",
    "GateDecision",
    "RunOutcome",
    "TrainingLog",
    "file_sha256",
    "is_held_out",
    "label_problem",
    "read_frames",
    "read_training_log",
    "split_ring_column",
    "validation_gate",
    "with_ring_column",
    "write_json",
]
