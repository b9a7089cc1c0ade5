from dadt_ros.model_card import card_markdown


def _kitti(car):
    per = {"3d_r40": {"moderate": car}, "bev_r40": {"moderate": car + 10}}
    return {
        "classes": {"Car": per, "Pedestrian": None},
        "ceiling": {"Car": {"3d_r40": {"moderate": 55.0}}},
    }


def test_card_lists_every_domain_with_its_numbers():
    summary = {
        "plan": {
            "config": "second_small",
            "sensor": "pandar40",
            "location_shift": 0.5,
            "seed": 0,
            "frames": 1200,
            "val_frames": 200,
        },
        "data": {"num_frames": 1200, "objects": {"Car": 10}},
        "epochs": 4,
        "steps": 1200,
        "wall_seconds": 1800.0,
    }
    domains = {
        "source_val": {"description": "src", "frames": 200, "kitti": _kitti(41.25)},
        "real_kitti": {"description": "real", "frames": 132, "kitti": _kitti(3.0)},
        "sim_waymo": {"skipped": "no data"},
    }
    text = card_markdown(summary, domains)
    assert "| source_val: src | 200 | 41.2 (51.2) | - |" in text
    assert "caps AP at 55.0" in text and "skipped: no data" in text
    assert "30.0 min" in text
    assert "the road 1.6 m below its sensor (the `pandar40` profile)" in text


def test_every_domain_is_scored_in_the_camera_view(monkeypatch, tmp_path):
    """The model crops the front and the simulator labels all around: an all-around score
    would count every object behind the sensor as a miss."""
    import dadt_ros.model_card as card

    seen = []

    class Frames(list):
        def __init__(self, root, fov_only):
            seen.append(("read", fov_only))
            super().__init__([object()])

    def evaluate(model, frames, metric, fov_only, progress):
        seen.append((metric, fov_only))
        return {}

    monkeypatch.setattr(card, "ensure_simulated", lambda recipe, progress: tmp_path)
    monkeypatch.setattr("dadt_ros.data.kitti.KittiDataset", Frames)
    monkeypatch.setattr("dadt_ros.eval.runner.evaluate_model", evaluate)
    monkeypatch.setattr("dadt_ros.models.checkpoint.load_checkpoint", lambda path: (None, None))
    monkeypatch.setattr("dadt_ros.data.shared_data.kitti_0005_root", lambda: tmp_path)
    results = card.evaluate_domains("model.pt", progress=False)
    assert set(results) == {d.name for d in card.DOMAINS}
    assert len(seen) == len(card.DOMAINS) * 2 + 1  # sim_waymo is scored twice (+ waymo)
    assert all(fov for _, fov in seen)
