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
