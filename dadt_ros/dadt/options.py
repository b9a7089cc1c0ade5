"""The options of DADT finetuning, in one place: each one's type, default, help and allowed values.

Everything that sets these options is built from this table or checked against it by a test
(``test/dadt/test_options.py``):

- :class:`dadt_ros.dadt.tuner.FinetuneConfig` is :class:`FinetuneOptions` plus the loss weights;
- ``dadt finetune`` adds one argument per option with a ``cli`` flag (:func:`add_arguments`);
- the adaptation node declares one parameter per option with ``node=True`` (:func:`node_parameters`),
  and ``config/adaptation_node.yaml`` lists them with the node's defaults;
- :class:`dadt_ros.runtime.adaptation.AdaptationConfig` is :class:`FinetuneOptions` plus the
  gate's and the worker's settings;
- the experiment cells (:mod:`research.experiments.cells`) name their options as here.

Adding an option is one entry in :data:`OPTIONS`, its field in :class:`FinetuneOptions`, and the
tuner's use of it. This module imports neither torch nor rclpy, so the node and the CLI can read it
without loading the model code.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from dadt_ros.compute.device import device_problem
from dadt_ros.compute.options import HELP as COMPUTE_HELP
from dadt_ros.compute.precision import PRECISIONS

METHODS: tuple[str, ...] = ("vanilla", "dadt")
#: PLBG beam selections: ``match`` keeps the target beams nearest the source sensor's elevation
#: table (see :mod:`dadt_ros.beams.plbg`), ``even`` keeps ``source_beams`` evenly spaced beams
#: (the paper's rule), ``auto`` is ``match`` when the source sensor is a known profile and
#: ``even`` otherwise (a checkpoint of some other sensor still finetunes).
PLBG_SELECTIONS: tuple[str, ...] = ("auto", "match", "even")
#: Teacher height: ``align`` shifts the teacher's cloud so the road lies as far below it as below
#: the source sensor; ``off`` (the paper) leaves it; ``auto`` is ``align`` where the source sensor
#: has a profile and the frames show a road. docs/results/session3.md measures it.
TEACHER_HEIGHTS: tuple[str, ...] = ("auto", "align", "off")
#: Validation metrics: KITTI moderate 3D AP R40, or Waymo LEVEL_1 AP.
METRICS: tuple[str, ...] = ("kitti", "waymo")
#: Where the student's head starts: ``keep`` the pre-trained one (where class names match),
#: ``new`` a freshly initialised one (the paper, section III-A).
HEADS: tuple[str, ...] = ("keep", "new")
#: Which validated checkpoint is kept: ``best`` scoring, ``last``, or ``auto`` (``last`` when the
#: validation part has fewer than :data:`TINY_VALIDATION_FRAMES` frames: their AP is too noisy
#: to choose by).
CHECKPOINT_RULES: tuple[str, ...] = ("auto", "best", "last")
TINY_VALIDATION_FRAMES = 5
#: Camera view: ``on`` trains and validates on the points inside camera 2's view only (the frames
#: need KITTI calibration), ``off`` on the whole cloud, ``auto`` ``on`` for real KITTI frames
#: (calibration, no simulator metadata: KITTI labels objects only inside that view).
CAMERA_VIEWS: tuple[str, ...] = ("auto", "on", "off")
#: The peak learning rate where none is given, by where the head starts. A fresh head trains at
#: the paper protocol's rate; a kept one at a tenth of it. At 2e-3, near the pre-training peak,
#: a kept head doubled sim_kitti's Car AP and lost two thirds of its Pedestrian AP; 2e-4 was the
#: best of 2e-3, 5e-4 and 2e-4 for both methods (docs/results/keep/report.md, ``keep_lr``,
#: measured on the simulated target only, never on the real frames).
LR_BY_HEAD: dict[str, float] = {"keep": 2e-4, "new": 2e-3}


_SAME: Any = object()  # Option.node_default when the node's default is the option's


class OptionError(ValueError):
    """An option value outside its type, choices or range."""


@dataclass(frozen=True)
class Range:
    """``low``..``high``; an ``open`` end excludes its bound, a None end is unbounded."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        # Two bounds checked alike, each on its own line, read better than one negated return.
        if self.high is not None and (value >= self.high if self.high_open else value > self.high):  # noqa: SIM103
            return False
        return True

    def __str__(self) -> str:
        low = "-inf" if self.low is None else f"{self.low:g}"
        high = "inf" if self.high is None else f"{self.high:g}"
        return f"{'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"


@dataclass(frozen=True)
class Option:
    """One finetuning option.

    ``kind`` is the value's type (bool, int, float, str or dict); ``optional`` allows None.
    ``cli`` is the ``dadt finetune`` flag ("" = not on the command line; for a bool that
    defaults to True it is the ``--no-...`` flag that turns it off). ``node`` declares it as an
    adaptation-node parameter; ROS parameters cannot be None, so an optional one is declared
    with ``ros_unset`` standing for None. ``node_default`` is the node's own default where it
    differs (its runs share the cores of a running detector).
    """

    name: str
    kind: type
    default: Any
    help: str
    choices: tuple[str, ...] | None = None
    range: Range | None = None
    optional: bool = False
    cli: str = ""
    node: bool = False
    ros_unset: Any = None
    node_default: Any = _SAME
    #: A check beyond type, choices and range (an open set of values such as ``cuda:N``).
    check: Callable[[Any], str | None] | None = None

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is not allowed, or None."""
        if value is None:
            return None if self.optional else f"{self.name} must be given (got None)"
        if self.kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, self.kind) or (self.kind is int and isinstance(value, bool)):
            return f"{self.name} must be a {self.kind.__name__}, got {value!r}"
        if self.choices is not None and value not in self.choices:
            return f"{self.name} {value!r} is not one of {', '.join(self.choices)}"
        if self.range is not None:
            if isinstance(value, float) and not math.isfinite(value):
                return f"{self.name} must be finite, got {value}"
            if value not in self.range:  # type: ignore[operator]  # numbers, checked above
                return f"{self.name} must be in {self.range}, got {value}"
        if self.check is not None:
            return self.check(value)
        return None

    @property
    def default_on_node(self) -> Any:
        """The default the adaptation node declares (the CLI's, unless the node has its own)."""
        return self.default if self.node_default is _SAME else self.node_default

    def to_ros(self, value: Any) -> Any:
        """``value`` as a ROS parameter value (None becomes the option's unset marker)."""
        return self.ros_unset if value is None else value

    def from_ros(self, value: Any) -> Any:
        """A ROS parameter value as the option's value (the unset marker becomes None)."""
        return None if self.optional and value == self.ros_unset else value

    def described(self) -> str:
        """The help with its range, as the node's parameter description (a ROS range cannot
        show an open end; choices go in the descriptor's constraints)."""
        if self.range is not None:
            unset = f"; {self.ros_unset!r} = unset" if self.optional else ""
            return f"{self.help} (range {self.range}{unset})"
        return self.help


_SHARE = Range(0.0, 1.0, high_open=True)

OPTIONS: tuple[Option, ...] = (
    Option(
        "method",
        str,
        # vanilla until DADT measures ahead on real frames: on the 22 held-out frames of the
        # real KITTI drive, 3 seeds, vanilla scored Car 54.9 +- 10.0 and DADT 51.6 +- 4.8, and
        # 19.4 against 14.8 on 27 frames of other drives (issue 20, docs/results/README.md)
        "vanilla",
        "finetuning method: vanilla (plain finetuning, the default while it measures better on "
        "real frames) or dadt (teacher distillation)",
        choices=METHODS,
        cli="--method",
        node=True,
    ),
    Option(
        "head",
        str,
        "keep",
        "where the student's head starts: keep the pre-trained head "
        "(where class names match; other classes start fresh), new: a freshly initialised "
        "head (the paper's protocol)",
        choices=HEADS,
        cli="--head",
        node=True,
    ),
    Option(
        "classes",
        str,
        None,
        "comma-separated class names the finetuned model detects "
        "(default: the checkpoint's); with head keep, classes the checkpoint knows keep "
        "their pre-trained heatmap rows and the others start fresh",
        optional=True,
        cli="--classes",
    ),
    Option(
        "plbg",
        bool,
        True,
        "DADT's teacher sees the target cloud resampled to the source "
        "sensor's beams (PLBG); off: the original cloud (ablation)",
        cli="--no-plbg",
        node=True,
    ),
    Option(
        "use_lo", bool, True, "DADT's object similarity loss L_o (off: ablation)", cli="--no-lo"
    ),
    Option(
        "use_lc", bool, True, "DADT's context similarity loss L_c (off: ablation)", cli="--no-lc"
    ),
    Option(
        "lambda_c",
        float,
        1.0,
        "weight of the context similarity loss",
        range=Range(0.0, None),
        cli="--lambda-c",
    ),
    Option(
        "lambda_o",
        float,
        1.0,
        "weight of the object similarity loss",
        range=Range(0.0, None),
        cli="--lambda-o",
    ),
    Option(
        "source_beams",
        int,
        40,
        "beams of the source sensor (even PLBG)",
        range=Range(1, 512),
        cli="--source-beams",
        node=True,
    ),
    Option(
        "plbg_select",
        str,
        "auto",
        "PLBG beams: match keeps the target beams nearest the "
        "source sensor's elevations; even keeps source_beams evenly spaced beams (the "
        "paper's rule); auto: match when the source sensor is a known profile, else even",
        choices=PLBG_SELECTIONS,
        cli="--plbg-select",
        node=True,
    ),
    Option(
        "source_sensor",
        str,
        None,
        "sensor profile whose elevations and mounting height "
        "the teacher uses (default: the checkpoint's sensor)",
        optional=True,
        cli="--source-sensor",
    ),
    Option(
        "teacher_height",
        str,
        "auto",
        "align: shift DADT's teacher cloud so the road lies "
        "as far below it as below the source sensor (its profile's mounting height); off: "
        "leave it (the paper); auto: align where the source sensor has a profile and the "
        "frames show a road",
        choices=TEACHER_HEIGHTS,
        cli="--teacher-height",
        node=True,
    ),
    Option(
        "target_mount_height",
        float,
        None,
        "the target sensor's height above the road in "
        "metres for teacher_height align (default: estimated from the frames' road points)",
        range=Range(0.0, 10.0, low_open=True, high_open=True),
        optional=True,
        cli="--target-mount-height",
        node=True,
        ros_unset=0.0,
    ),
    Option(
        "steps",
        int,
        400,
        "optimiser-step budget of a run",
        range=Range(1, 1_000_000),
        cli="--steps",
        node=True,
        node_default=200,
    ),
    Option(
        "time_budget_s",
        float,
        0.0,
        "wall-time budget of a run in seconds; the run stops "
        "at the first step past it and keeps a validated checkpoint (0 = none)",
        range=Range(0.0, None),
        cli="--time-budget-s",
        node=True,
    ),
    Option(
        "patience",
        int,
        0,
        "early stopping: stop after this many validations in a row "
        "without a better score (0 = off)",
        range=Range(0, 1000),
        cli="--patience",
        node=True,
    ),
    Option(
        "batch_size",
        int,
        4,
        "frames per optimiser step",
        range=Range(1, 256),
        cli="--batch-size",
        node=True,
    ),
    Option(
        "lr",
        float,
        None,
        f"peak learning rate (default: {LR_BY_HEAD['keep']:g} with head keep, "
        f"{LR_BY_HEAD['new']:g} with head new)",
        range=Range(1e-7, 1.0),
        optional=True,
        cli="--lr",
        node=True,
        ros_unset=0.0,
    ),
    Option(
        "weight_decay",
        float,
        0.01,
        "AdamW weight decay",
        range=Range(0.0, 1.0),
        cli="--weight-decay",
    ),
    Option(
        "val_fraction",
        float,
        0.2,
        "share of the frames held out for validation (at least one frame when above 0)",
        range=_SHARE,
        cli="--val-fraction",
        node=True,
    ),
    Option(
        "validations",
        int,
        4,
        "validations per run, evenly spread",
        range=Range(1, 100),
        cli="--validations",
        node=True,
        node_default=2,
    ),
    Option(
        "checkpoint_rule",
        str,
        "auto",
        "checkpoint kept: best validation score, last, or "
        f"auto (last when fewer than {TINY_VALIDATION_FRAMES} frames validate, else best)",
        choices=CHECKPOINT_RULES,
        cli="--checkpoint-rule",
        node=True,
    ),
    Option(
        "ema_decay",
        float,
        None,
        "decay of an exponential moving average of the weights, "
        "validated and kept instead of them (e.g. 0.99; the paper's continual setting)",
        range=Range(0.0, 1.0, low_open=True, high_open=True),
        optional=True,
        cli="--ema",
    ),
    Option(
        "metric",
        str,
        "kitti",
        "validation AP: kitti (moderate 3D R40) or waymo (L1), mean over classes with ground truth",
        choices=METRICS,
        cli="--metric",
        node=True,
    ),
    Option(
        "camera_view",
        str,
        "auto",
        "on: train and validate only on the points inside "
        "camera 2's view (needs KITTI calibration); off: the whole cloud; auto: on for real "
        "KITTI frames (calibration, no simulator metadata), whose labels exist only there",
        choices=CAMERA_VIEWS,
        cli="--camera-view",
    ),
    Option(
        "precision",
        str,
        "auto",
        COMPUTE_HELP["precision"],
        choices=PRECISIONS,
        cli="--precision",
        node=True,
    ),
    Option(
        "device",
        str,
        "auto",
        COMPUTE_HELP["device"],
        cli="--device",
        node=True,
        check=device_problem,
    ),
    Option(
        "threads",
        int,
        0,
        COMPUTE_HELP["threads"],
        range=Range(0, 1024),
        cli="--threads",
    ),
    Option(
        "seed",
        int,
        0,
        "seed of the split, the head and the data order",
        range=Range(0, 2**31 - 1),
        cli="--seed",
        node=True,
    ),
    Option(
        "copy_paste",
        int,
        0,
        "copy-paste augmentation: fill each finetuning scene up to this many objects of every "
        "trained class with objects (points and box) cut from the finetuning frames, pasted at "
        "their recorded place where they overlap no box in bird's-eye view, the scene's points "
        "inside a pasted box removed (0: off)",
        range=Range(0, 100),
        cli="--copy-paste",
        node=False,
    ),
    Option(
        "augment",
        dict,
        None,
        "augmentation (train.augment keys); None: the pre-training config's",
        optional=True,
    ),
    Option(
        "fov_deg",
        float,
        -1.0,
        "horizontal field of view the training points are cropped "
        "to in degrees; None: the whole cloud; -1: the pre-training config's value",
        range=Range(-1.0, 360.0),
        optional=True,
    ),
)
BY_NAME: dict[str, Option] = {option.name: option for option in OPTIONS}
NODE_OPTIONS: tuple[Option, ...] = tuple(option for option in OPTIONS if option.node)


def problems(values: Mapping[str, Any]) -> list[str]:
    """Every problem of the finetuning options in ``values`` (other keys are ignored)."""
    found = [BY_NAME[name].problem(value) for name, value in values.items() if name in BY_NAME]
    return [problem for problem in found if problem is not None]


def _field(name: str) -> Any:
    return BY_NAME[name].default


@dataclass
class FinetuneOptions:
    """The finetuning options as values; :data:`OPTIONS` documents and bounds each field."""

    method: str = _field("method")
    head: str = _field("head")
    classes: str | None = _field("classes")
    plbg: bool = _field("plbg")
    use_lo: bool = _field("use_lo")
    use_lc: bool = _field("use_lc")
    lambda_c: float = _field("lambda_c")
    lambda_o: float = _field("lambda_o")
    source_beams: int = _field("source_beams")
    plbg_select: str = _field("plbg_select")
    source_sensor: str | None = _field("source_sensor")
    teacher_height: str = _field("teacher_height")
    target_mount_height: float | None = _field("target_mount_height")
    steps: int = _field("steps")
    time_budget_s: float = _field("time_budget_s")
    patience: int = _field("patience")
    batch_size: int = _field("batch_size")
    lr: float | None = _field("lr")
    weight_decay: float = _field("weight_decay")
    val_fraction: float = _field("val_fraction")
    validations: int = _field("validations")
    checkpoint_rule: str = _field("checkpoint_rule")
    ema_decay: float | None = _field("ema_decay")
    metric: str = _field("metric")
    camera_view: str = _field("camera_view")
    precision: str = _field("precision")
    device: str = _field("device")
    threads: int = _field("threads")
    seed: int = _field("seed")
    copy_paste: int = _field("copy_paste")
    augment: dict[str, Any] | None = _field("augment")
    fov_deg: float | None = _field("fov_deg")

    def __post_init__(self) -> None:
        found = self.problems()
        if found:
            raise OptionError("; ".join(found))

    def problems(self) -> list[str]:
        """Every bad value of the options, one message each (empty: all valid)."""
        found = problems(self.options())
        if self.classes is not None and not all(self.class_names() or ()):
            found.append(f"classes {self.classes!r} holds an empty class name")
        return found

    def class_names(self) -> tuple[str, ...] | None:
        """:attr:`classes` as a tuple, None for the checkpoint's."""
        if self.classes is None:
            return None
        return tuple(name.strip() for name in self.classes.split(","))

    def peak_lr(self) -> float:
        """:attr:`lr`, or where it is None the default for :attr:`head` (:data:`LR_BY_HEAD`)."""
        return LR_BY_HEAD[self.head] if self.lr is None else self.lr

    def options(self) -> dict[str, Any]:
        """The finetuning options alone (a subclass's own fields left out)."""
        return {option.name: getattr(self, option.name) for option in OPTIONS}


# ------------------------------------------------------------------------------ the CLI


def _argument_type(option: Option) -> Any:
    def parse(text: str) -> Any:
        try:
            value = option.kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a {option.kind.__name__}: {text!r}") from None
        problem = option.problem(value)
        if problem is not None:
            raise argparse.ArgumentTypeError(problem)
        return value

    parse.__name__ = option.kind.__name__  # argparse names the type in its errors
    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One argument per option with a ``cli`` flag; its ``dest`` is the option's name."""
    for option in OPTIONS:
        if not option.cli:
            continue
        if option.kind is bool:
            action = "store_false" if option.default else "store_true"
            parser.add_argument(
                option.cli,
                dest=option.name,
                action=action,
                default=option.default,
                help=f"{'turn off' if option.default else 'turn on'}: {option.help}",
            )
            continue
        shown = (
            "" if option.optional and option.default is None else f" (default: {option.default})"
        )
        parser.add_argument(
            option.cli,
            dest=option.name,
            type=None if option.choices else _argument_type(option),  # type: ignore[arg-type]
            choices=option.choices,
            default=option.default,
            metavar=None if option.choices else option.name.upper(),
            help=option.help + shown,
        )


def from_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The options :func:`add_arguments` parsed, by name."""
    return {option.name: getattr(args, option.name) for option in OPTIONS if option.cli}


# -------------------------------------------------------------------------- the node


@dataclass(frozen=True)
class NodeParameter:
    """What the adaptation node declares for one option (rclpy builds the descriptor)."""

    default: Any
    description: str
    float_range: tuple[float, float] | None = None
    int_range: tuple[int, int] | None = None
    choices: tuple[str, ...] | None = None


_ROS_FLOAT_LIMIT = 1e12  # ROS ranges are closed and bounded: the widest the node declares
_ROS_INT_LIMIT = 2**31 - 1


def node_parameters() -> dict[str, NodeParameter]:
    """The node's finetuning parameters. A ROS range is closed, so an open end is declared at
    its bound and the schema's check (run by :class:`AdaptationConfig`) refuses the bound itself
    with a clear error; an optional option's range also holds its ``ros_unset`` value."""
    out = {}
    for option in NODE_OPTIONS:
        float_range = int_range = None
        if option.range is not None:
            low, high = option.range.low, option.range.high
            if option.kind is float:
                limits = [
                    -_ROS_FLOAT_LIMIT if low is None else float(low),
                    _ROS_FLOAT_LIMIT if high is None else float(high),
                ]
                if option.optional:
                    limits = [min(limits[0], option.ros_unset), max(limits[1], option.ros_unset)]
                float_range = (limits[0], limits[1])
            else:
                int_range = (
                    -_ROS_INT_LIMIT if low is None else int(low),
                    _ROS_INT_LIMIT if high is None else int(high),
                )
        out[option.name] = NodeParameter(
            default=option.to_ros(option.default_on_node),
            description=option.described(),
            float_range=float_range,
            int_range=int_range,
            choices=option.choices,
        )
    return out


def from_node_values(values: Mapping[str, Any]) -> dict[str, Any]:
    """Node parameter values (``ros_unset`` for None) as option values, by name."""
    return {
        option.name: option.from_ros(values[option.name])
        for option in NODE_OPTIONS
        if option.name in values
    }
