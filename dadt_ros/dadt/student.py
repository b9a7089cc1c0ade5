"""The student a finetune trains: the pre-trained backbone under the head ``head`` asks for.

``head="keep"`` carries the pre-trained head over (every class-independent tensor, and the
per-class rows of the classes the checkpoint knows, matched by name); ``head="new"`` starts it
from a seeded random initialisation (the paper's section III-A). :mod:`dadt_ros.dadt.tuner`
builds its student here.
"""

from __future__ import annotations

import copy

import torch

from dadt_ros.dadt.options import FinetuneOptions
from dadt_ros.models.detector import Detector


def per_class_keys(head: torch.nn.Module) -> set[str]:
    """The state-dict keys of ``head`` with one row per class: the heatmap branch's output
    layer (the center head's ``branches.heatmap`` Sequential ends in the per-class conv)."""
    keys = [key for key in head.state_dict() if key.startswith("branches.heatmap.")]
    if not keys:
        return set()
    last = max(int(key.split(".")[2]) for key in keys)
    return {key for key in keys if key.split(".")[2] == str(last)}


def carry_head(student: Detector, pretrained: Detector) -> list[str]:
    """Copy ``pretrained``'s head into ``student``'s where it fits: every class-independent
    tensor, and the per-class rows of the classes both know (by name). Returns the student's
    classes that keep their fresh initialisation."""
    old_names, new_names = pretrained.class_names, student.class_names
    old_state = pretrained.dense_head.state_dict()
    new_state = student.dense_head.state_dict()
    rows = per_class_keys(student.dense_head)
    pairs = [(new_names.index(n), old_names.index(n)) for n in new_names if n in old_names]
    with torch.no_grad():
        for key, value in new_state.items():
            old = old_state.get(key)
            if old is None:
                continue
            if key in rows:
                for new_row, old_row in pairs:
                    value[new_row].copy_(old[old_row])
            elif old.shape == value.shape:
                value.copy_(old)
            else:
                raise ValueError(
                    f"head tensor {key} is {tuple(old.shape)} in the checkpoint but "
                    f"{tuple(value.shape)} in the student: head 'keep' cannot carry it"
                )
    return [name for name in new_names if name not in old_names]


def student_model(model: Detector, config: FinetuneOptions) -> tuple[Detector, list[str]]:
    """The student: a copy of ``model``'s backbone, with ``config.classes`` (default: the
    checkpoint's) and the head ``config.head`` says. Returns it and its classes whose head rows
    start fresh (all with ``new``)."""
    classes = config.class_names() or model.class_names
    if classes == model.class_names:
        student = copy.deepcopy(model)
        if config.head == "keep":
            return student, []
    else:
        student = Detector({**model.config, "class_names": list(classes)}).to(model.device)
        student.backbone.load_state_dict(model.backbone.state_dict())
    student.reset_head(config.seed)  # seeded, so rows that start fresh are reproducible
    if config.head == "new":
        return student, list(classes)
    return student, carry_head(student, model)
