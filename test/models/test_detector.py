import numpy as np
import pytest
import torch

from dadt_ros.data.frame import Detections
from dadt_ros.models import Detector, ModelConfigError, build_detector, load_config, points_to_batch
from dadt_ros.models.config import CONFIG_DIR
from dadt_ros.models.detector import unwrap
from dadt_ros.train import DetectionDataset, collate
from dadt_ros.train.synthetic import TINY_POINT_RANGE, synthetic_frames, tiny_model_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def frames():
    return synthetic_frames(2, seed=3, x_range=(3, 23), y_range=(-10, 10))


@pytest.mark.parametrize(
    ("encoder", "shared_regression"), [("pillars", False), ("second", False), ("pillars", True)]
)
def test_shapes_through_every_component(encoder, shared_regression, frames):
    torch.manual_seed(0)
    config = tiny_model_config(encoder)
    config["head"]["shared_regression"] = shared_regression
    model = build_detector(config)
    batch = collate([DetectionDataset(frames, TINY_POINT_RANGE)[i] for i in range(2)])
    grid = model.bev_grid
    raw = model.backbone.encoder_3d(batch)
    assert raw.shape[0] == 2 and raw.shape[1] == model.backbone.encoder_3d.out_channels
    bev = model.extract_bev(batch)
    assert bev.shape == (2, model.bev_channels, grid.height, grid.width)
    out = model.head(bev)
    assert out["heatmap"].shape == (2, 3, grid.height, grid.width)
    for name, width in {"offset": 2, "z": 1, "dims": 3, "rot": 2}.items():
        assert out[name].shape == (2, width, grid.height, grid.width)
    loss, logs = model.loss(out, model.build_targets(batch))
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert set(logs) == {"heatmap", "offset", "z", "dims", "rot"}
    loss.backward()
    assert all(p.grad is not None for p in model.parameters())
    detections = model.predict([f.points for f in frames], score_threshold=0.0)
    assert len(detections) == 2 and isinstance(detections[0], Detections)
    assert set(detections[0].names) <= {"Car", "Pedestrian", "Cyclist"}
    assert model.training  # predict restores the mode


def test_bev_grid_maps_lidar_xy_to_cells():
    model = build_detector(tiny_model_config("pillars"))
    grid = model.bev_grid
    assert (grid.height, grid.width) == (80, 80) and grid.cell_size == pytest.approx((0.32, 0.32))
    col_row = grid.xy_to_cell(np.array([[0.0, -12.8], [25.6 - 1e-6, 12.8 - 1e-6], [1.0, 0.0]]))
    np.testing.assert_array_equal(np.floor(col_row).astype(int), [[0, 0], [79, 79], [3, 40]])
    xy = np.array([[3.3, -4.4]])
    np.testing.assert_allclose(grid.cell_to_xy(grid.xy_to_cell(xy)), xy)
    as_tensor = grid.xy_to_cell(torch.tensor(xy))
    np.testing.assert_allclose(as_tensor.numpy(), grid.xy_to_cell(xy))


def test_reset_head_keeps_backbone_and_is_seeded():
    model = build_detector(tiny_model_config("pillars"))
    backbone = {k: v.clone() for k, v in model.backbone.state_dict().items()}
    head_before = [p.clone() for p in model.dense_head.parameters()]
    rng_before = torch.get_rng_state()
    model.reset_head(seed=7)
    assert torch.equal(torch.get_rng_state(), rng_before)
    assert all(torch.equal(v, model.backbone.state_dict()[k]) for k, v in backbone.items())
    head_a = [p.clone() for p in model.dense_head.parameters()]
    assert any(not torch.equal(a, b) for a, b in zip(head_a, head_before, strict=True))
    model.reset_head(seed=7)
    assert all(
        torch.equal(a, b) for a, b in zip(head_a, model.dense_head.parameters(), strict=True)
    )


def test_frozen_backbone_copy_runs_on_another_cloud(frames):
    import copy

    model = build_detector(tiny_model_config("second"))
    teacher = copy.deepcopy(model.backbone).eval().requires_grad_(False)
    sparse = frames[0].points[::3]
    bev = teacher(points_to_batch([sparse]))
    assert bev.shape[2:] == (model.bev_grid.height, model.bev_grid.width)
    assert not bev.requires_grad


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_configs_build(path):
    config = load_config(path)
    model = Detector(config["model"])
    assert model.class_names == ("Car", "Pedestrian", "Cyclist")
    assert model.bev_grid.height > 0 and model.bev_grid.width > 0


def test_unknown_component_names_are_clear_errors():
    config = tiny_model_config("pillars")
    config["encoder_3d"] = {"name": "pointnet++"}
    with pytest.raises(
        ModelConfigError, match=r"unknown 3D encoder 'pointnet\+\+'; known: pillars, second"
    ):
        build_detector(config)
    config = tiny_model_config("pillars")
    config["head"]["name"] = "anchor"
    with pytest.raises(ModelConfigError, match="unknown dense head 'anchor'; known: center"):
        build_detector(config)


def test_bad_component_options_are_clear_errors():
    config = tiny_model_config("pillars")
    config["bev_encoder"]["layer_nmus"] = [1, 1]
    with pytest.raises(ModelConfigError, match="bad options for BEV encoder 'multiscale'"):
        build_detector(config)
    config = tiny_model_config("pillars")
    del config["head"]
    with pytest.raises(ModelConfigError, match="lacks head"):
        build_detector(config)
    config = tiny_model_config("pillars")
    config["bev_encoder"]["upsample_strides"] = [1, 1]
    with pytest.raises(ModelConfigError, match="different resolutions"):
        build_detector(config)


def test_load_config_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="known in"):
        load_config("no_such_model")
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: {}\n")
    with pytest.raises(ModelConfigError, match="top-level 'model'"):
        load_config(bad)


def test_unwrap_finds_the_detector_inside_a_wrapper():
    model = build_detector(tiny_model_config("pillars"))

    class Wrapper(torch.nn.Module):
        def __init__(self, module):
            super().__init__()
            self.module = module

    assert unwrap(Wrapper(model)) is model
    with pytest.raises(TypeError, match="expected a Detector"):
        unwrap(torch.nn.Linear(1, 1))


@pytest.mark.parametrize("encoder", ["pillars", "second"])
def test_empty_and_lone_point_clouds_give_valid_output(encoder, frames):
    model = build_detector(tiny_model_config(encoder)).eval()
    normal = model.extract_bev(points_to_batch([frames[0].points]))
    clouds = [
        np.zeros((0, 4), np.float32),  # nothing at all
        np.array([[5.0, 0.0, -1.0, 0.5]], np.float32),  # one voxel
        np.array([[5.0, 0.0, 0.9, 0.5]], np.float32),  # one voxel in the top z slice
        np.array([[500.0, 0.0, -1.0, 0.5]], np.float32),  # out of range
    ]
    for cloud in clouds:
        bev = model.extract_bev(points_to_batch([cloud, cloud]))
        assert bev.shape[1:] == normal.shape[1:]
        assert all(isinstance(d, Detections) for d in model.predict([cloud, cloud]))
    assert model.predict([]) == []
