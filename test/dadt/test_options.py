"""The finetuning options schema and every place that sets the options agree: the tuner's config,
``dadt finetune``'s arguments, the adaptation node's parameters and YAML and AdaptationConfig (the
experiment cells: test/research/experiments/test_cells_options.py)."""

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from dadt_ros.dadt import options
from dadt_ros.dadt.options import BY_NAME, NODE_OPTIONS, OPTIONS, FinetuneOptions, OptionError

REPO = Path(__file__).resolve().parents[2]


def test_importing_the_options_loads_neither_torch_nor_rclpy():
    code = (
        "import json, sys; import dadt_ros.dadt.options, dadt_ros.commands.finetune; "
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'rclpy'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []


def test_the_dataclass_has_one_field_per_option_with_its_default():
    fields = dataclasses.fields(FinetuneOptions)
    assert [f.name for f in fields] == [o.name for o in OPTIONS]
    assert {f.name: f.default for f in fields} == {o.name: o.default for o in OPTIONS}
    assert FinetuneOptions().problems() == []
    for option in OPTIONS:  # every default is allowed by its own rules
        assert option.problem(option.default) is None, option.name
        assert option.problem(option.default_on_node) is None, option.name


def test_values_outside_type_choices_or_range_are_one_clear_error():
    with pytest.raises(OptionError, match="method 'sgd' is not one of vanilla, dadt"):
        FinetuneOptions(method="sgd")
    with pytest.raises(OptionError, match=r"steps must be in \[1, 1e\+06\], got 0"):
        FinetuneOptions(steps=0)
    with pytest.raises(OptionError, match="head must be a str"):
        FinetuneOptions(head=True)
    with pytest.raises(OptionError, match="classes 'Car,' holds an empty class name"):
        FinetuneOptions(classes="Car,")
    with pytest.raises(OptionError, match="lr must be finite"):
        FinetuneOptions(lr=float("nan"))
    two = pytest.raises(OptionError, match=r"time_budget_s .*; patience")
    with two:
        FinetuneOptions(time_budget_s=-1.0, patience=-1)
    assert FinetuneOptions(lr=1).lr == 1  # an int where a float is asked is a number too


def test_the_learning_rate_follows_the_head_unless_given():
    from dadt_ros.dadt.options import LR_BY_HEAD, from_node_values

    assert FinetuneOptions().lr is None and FinetuneOptions().head == "keep"
    assert FinetuneOptions().peak_lr() == LR_BY_HEAD["keep"] < LR_BY_HEAD["new"]
    assert FinetuneOptions(head="new").peak_lr() == LR_BY_HEAD["new"]
    assert FinetuneOptions(head="new", lr=1e-4).peak_lr() == 1e-4
    assert from_node_values({"lr": 0.0}) == {"lr": None}  # the node's 0.0 means "by head"
    with pytest.raises(OptionError, match="lr must be in"):
        FinetuneOptions(lr=0.0)


def test_target_mount_height_has_one_range_everywhere():
    """Issue 14: it was (0, 10) in the tuner and [0, 10) in the node's settings."""
    from dadt_ros.dadt.tuner import FinetuneConfig
    from dadt_ros.runtime.adaptation import AdaptationConfig, AdaptationError

    for bad in (0.0, 10.0, -1.0):
        with pytest.raises(OptionError, match=r"target_mount_height must be in \(0, 10\)"):
            FinetuneConfig(target_mount_height=bad)
        with pytest.raises(AdaptationError, match=r"target_mount_height must be in \(0, 10\)"):
            AdaptationConfig(target_mount_height=bad)
    assert FinetuneConfig(target_mount_height=9.99).target_mount_height == 9.99
    assert (
        AdaptationConfig(target_mount_height=9.99).finetune_options()["target_mount_height"] == 9.99
    )
    # the node's 0.0 is "unset": estimated from the frames
    assert (
        AdaptationConfig.from_parameters({"target_mount_height": 0.0}).target_mount_height is None
    )


def _finetune_parser() -> argparse.ArgumentParser:
    from dadt_ros.commands import finetune

    root = argparse.ArgumentParser()
    finetune.register(root.add_subparsers())
    return root


def _actions(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """By flag."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {flag: a for a in sub.choices["finetune"]._actions for flag in a.option_strings}


def test_the_cli_has_one_argument_per_option_with_its_default_and_choices():
    parser = _finetune_parser()
    args = parser.parse_args(["finetune", "--data", "d", "--out", "o.pt"])
    assert options.from_arguments(args) == {o.name: o.default for o in OPTIONS if o.cli}
    actions = _actions(parser)
    dests = {a.dest for a in actions.values()}
    for option in OPTIONS:
        if not option.cli:
            assert option.name not in dests
            continue
        action = actions[option.cli]
        assert action.dest == option.name
        assert tuple(action.choices) == option.choices if option.choices else action.choices is None
    # old spellings still work; bools default to on and --no-... turns them off
    args = parser.parse_args(
        ["finetune", "--data", "d", "--out", "o", "--no-lo", "--fov-only", "--ema", "0.9"]
    )
    assert (args.use_lo, args.camera_view, args.ema_decay, args.plbg) == (False, "on", 0.9, True)
    assert (
        parser.parse_args(["finetune", "--data", "d", "--out", "o", "--head", "new"]).head == "new"
    )


@pytest.mark.parametrize(
    ("flag", "value", "accepted"),
    [
        ("--target-mount-height", "0", False),
        ("--target-mount-height", "10", False),
        ("--target-mount-height", "1.7", True),
        ("--steps", "0", False),
        ("--val-fraction", "1", False),
        ("--time-budget-s", "-1", False),
        ("--threads", "0", True),
        ("--head", "old", False),
        ("--precision", "bf16", True),
        ("--copy-paste", "-1", False),
        ("--copy-paste", "101", False),
        ("--copy-paste", "6", True),
        ("--ema", "1", False),
        ("--ema", "0.99", True),
    ],
)
def test_the_cli_checks_each_range_as_the_schema_does(flag, value, accepted, capsys):
    parser = _finetune_parser()
    argv = ["finetune", "--data", "d", "--out", "o", flag, value]
    if accepted:
        parser.parse_args(argv)
        return
    with pytest.raises(SystemExit):
        parser.parse_args(argv)
    assert flag in capsys.readouterr().err


def test_the_node_declares_each_node_option_with_the_schemas_default_and_range():
    pytest.importorskip("rclpy")
    from dadt_ros.nodes.adaptation_node import PARAMETERS
    from dadt_ros.runtime.adaptation import AdaptationConfig

    for option in NODE_OPTIONS:
        default, descriptor = PARAMETERS[option.name]
        assert default == option.to_ros(option.default_on_node), option.name
        assert type(default) is type(option.to_ros(option.default_on_node))
        assert descriptor.read_only and descriptor.description.startswith(option.help)
        if option.choices:
            assert descriptor.additional_constraints == f"one of: {', '.join(option.choices)}"
        if option.range is not None and option.kind is float:
            (bounds,) = descriptor.floating_point_range
            low = option.range.low if option.range.low is not None else -1e12
            assert bounds.from_value == min(low, option.ros_unset if option.optional else low)
            assert bounds.to_value == (option.range.high if option.range.high is not None else 1e12)
        if option.range is not None and option.kind is int:
            (bounds,) = descriptor.integer_range
            assert (bounds.from_value, bounds.to_value) == (option.range.low, option.range.high)
    # no option is declared by hand beside them, and the node's own settings are not options
    own = set(PARAMETERS) - {o.name for o in NODE_OPTIONS}
    assert not own & set(BY_NAME)
    # every parameter at its default builds the settings, with the node's defaults
    settings = AdaptationConfig.from_parameters(
        {name: value for name, (value, _) in PARAMETERS.items()}
    )
    assert settings.steps == BY_NAME["steps"].default_on_node == 200 and settings.head == "keep"
    assert settings.target_mount_height is None


def test_the_yaml_sets_node_options_to_the_schemas_node_defaults():
    values = yaml.safe_load((REPO / "config" / "adaptation_node.yaml").read_text())["/**"][
        "ros__parameters"
    ]
    named = {name: value for name, value in values.items() if name in BY_NAME}
    assert {"method", "head", "steps", "target_mount_height", "checkpoint_rule"} <= set(named)
    for name, value in named.items():
        option = BY_NAME[name]
        assert option.node, f"{name} is in the YAML but not a node parameter"
        expected = option.to_ros(option.default_on_node)
        assert value == expected and type(value) is type(expected), name


def test_adaptation_config_is_the_options_plus_the_nodes_own_settings():
    from dadt_ros.dadt.tuner import FinetuneConfig
    from dadt_ros.runtime.adaptation import AdaptationConfig

    names = [f.name for f in dataclasses.fields(AdaptationConfig)]
    assert names[: len(OPTIONS)] == [o.name for o in OPTIONS]
    settings = AdaptationConfig(head="new", time_budget_s=30.0, worker_threads=2)
    config = FinetuneConfig(
        **json.loads(json.dumps(settings.finetune_options()))
    )  # as the job file
    assert (config.head, config.time_budget_s, config.threads, config.steps) == (
        "new",
        30.0,
        2,
        200,
    )
