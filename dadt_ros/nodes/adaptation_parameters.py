"""The adaptation node's parameters: its own (frames, buffer, runs, the trainer process), the
cloud parameters both nodes share (:mod:`dadt_ros.nodes.inputs`) and the finetuning options
that :mod:`dadt_ros.dadt.options` declares (method, head, steps, ...)."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor

from dadt_ros.compute.threads import WORKER_NICE
from dadt_ros.dadt.options import node_parameters
from dadt_ros.nodes.inputs import SHARED_PARAMETERS
from dadt_ros.nodes.lifecycle import parameter_descriptor

#: name -> (default, descriptor); all read-only (a run's settings are fixed when it starts).
PARAMETERS: dict[str, tuple[Any, ParameterDescriptor]] = {
    **SHARED_PARAMETERS,
    "stamp_tolerance_ms": (
        1.0,
        parameter_descriptor(
            "Largest cloud/label stamp difference that pairs", float_range=(0.0, 1e3)
        ),
    ),
    "match_timeout_s": (
        2.0,
        parameter_descriptor(
            "Unpaired clouds/labels older than this are dropped", float_range=(0.01, 600.0)
        ),
    ),
    "frame_id": (
        "",
        parameter_descriptor(
            "Frame labels must be in ('' = any); labels in another frame than their cloud's are "
            "moved into the cloud's with TF"
        ),
    ),
    "ground_frame": (
        "",
        parameter_descriptor(
            "TF frame whose z = 0 is the road (base_footprint): set, a run whose "
            "target_mount_height is 0 takes the clouds' frame's height in it from TF"
        ),
    ),
    "buffer_dir": (
        "",
        parameter_descriptor("Persisted frame buffer; '' = <cache>/adaptation/buffer"),
    ),
    "buffer_capacity": (
        500,
        parameter_descriptor("Frames kept (oldest evicted)", int_range=(2, 1_000_000)),
    ),
    "train_every_n": (
        50,
        parameter_descriptor(
            "Start a run after this many new frames; 0 = only on ~/adapt", int_range=(0, 1_000_000)
        ),
    ),
    "min_frames": (
        5,
        parameter_descriptor("Frames a run needs at least", int_range=(2, 1_000_000)),
    ),
    "tolerance_ap": (
        1.0,
        parameter_descriptor(
            "Publish unless validation AP is worse than the current model's by more",
            float_range=(0.0, 100.0),
        ),
    ),
    "max_grad_norm": (
        1e6,
        parameter_descriptor(
            "A logged gradient norm above this stops the run; 0 = off", float_range=(0.0, 1e12)
        ),
    ),
    "worker_threads": (
        0,
        parameter_descriptor(
            "Compute threads of the trainer (0: the cores an inference node beside it leaves, at "
            "least 1)",
            int_range=(0, 256),
        ),
    ),
    "worker_nice": (
        WORKER_NICE,
        parameter_descriptor(
            "Niceness added to the trainer process, so inference keeps shared cores",
            int_range=(0, 19),
        ),
    ),
    # The finetuning options (method, head, steps, ...): dadt_ros.dadt.options declares them.
    **{
        name: (
            parameter.default,
            parameter_descriptor(
                parameter.description,
                float_range=parameter.float_range,
                int_range=parameter.int_range,
                choices=parameter.choices,
            ),
        )
        for name, parameter in node_parameters().items()
    },
}
