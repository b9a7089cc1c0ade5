"""The adaptation settings: bad values refused with one clear error, options the tuner takes."""

import pytest

from dadt_ros.runtime.adaptation.config import AdaptationConfig, AdaptationError


def test_config_refuses_bad_values_with_one_clear_error():
    with pytest.raises(AdaptationError, match="method 'sgd'"):
        AdaptationConfig(method="sgd")
    with pytest.raises(AdaptationError, match="val_fraction"):
        AdaptationConfig(val_fraction=1.0)
    with pytest.raises(AdaptationError, match="min_frames"):
        AdaptationConfig(min_frames=1)
    with pytest.raises(AdaptationError, match="plbg_select 'random'"):
        AdaptationConfig(plbg_select="random")
    assert AdaptationConfig(plbg_select="even").finetune_options()["plbg_select"] == "even"
    with pytest.raises(AdaptationError, match="teacher_height 'up'"):
        AdaptationConfig(teacher_height="up")
    with pytest.raises(AdaptationError, match="target_mount_height"):
        AdaptationConfig(target_mount_height=-1.0)
    options = AdaptationConfig(teacher_height="align").finetune_options()
    assert options["teacher_height"] == "align" and options["target_mount_height"] is None
    assert (
        AdaptationConfig(target_mount_height=2.1).finetune_options()["target_mount_height"] == 2.1
    )


def test_finetune_options_are_accepted_by_the_tuner():
    from dadt_ros.dadt.tuner import FinetuneConfig

    FinetuneConfig(**AdaptationConfig(teacher_height="align").finetune_options())  # accepted
