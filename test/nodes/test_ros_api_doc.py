"""docs/ros_api.md lists every parameter of both nodes with its default (the table cannot drift
from the code)."""

from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from dadt_ros.nodes import adaptation_node, inference_node
from dadt_ros.paths import REPO_DIR

DOC = (REPO_DIR / "docs" / "ros_api.md").read_text(encoding="utf-8")


def _cell(default: object) -> str:
    if isinstance(default, bool):
        return f"`{str(default).lower()}`"
    return f'`"{default}"`' if isinstance(default, str) else f"`{default}`"


@pytest.mark.parametrize("module", [inference_node, adaptation_node], ids=lambda m: m.NODE_NAME)
def test_every_parameter_is_in_the_ros_api_table_with_its_default(module):
    section = DOC.split(f"### {module.NODE_NAME}\n", 1)[1].split("\n### ", 1)[0]
    rows = {
        line.split("|")[1].strip(" `"): line
        for line in section.splitlines()
        if line.startswith("| `")
    }
    for name, (default, _descriptor) in {**module.PARAMETERS, "autostart": (True, None)}.items():
        assert name in rows, f"docs/ros_api.md: no row for {module.NODE_NAME}'s {name}"
        assert rows[name].split("|")[3].strip() == _cell(default), rows[name]
    assert set(rows) == {*module.PARAMETERS, "autostart"}  # and none that is gone
