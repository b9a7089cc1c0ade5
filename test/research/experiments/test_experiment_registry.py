import json

import pytest

from research.experiments import registry
from research.experiments import studies as _studies  # noqa: F401  (registers them all)
from research.experiments.protocol import quick_protocol
from research.experiments.registry import Experiment, experiments, register
from research.experiments.report import Section
from research.experiments.runner import NAMES, ORDER, run_experiments


def test_order_comes_from_the_registered_positions():
    # The order every earlier report used; the registry now decides it.
    # real_test (the real protocol, issue 20) leads: the headline number.
    expected = (
        "real_test",
        "table1",
        "table1_keep",
        "keep_lr",
        "keep_dadt",
        "real",
        "real_folds",
        "ablation",
        "lambdas",
        "height",
        "continual",
        "semi",
        "figures",
    )
    assert ORDER == tuple(experiments()) == expected
    assert (*expected, "all") == NAMES
    assert experiments()["real"].skip_without_data
    assert experiments()["figures"].after_cells is not None
    assert [n for n, e in experiments().items() if e.after_cells or e.skip_without_data] == [
        "real_test",
        "real",
        "real_folds",
        "figures",
    ]
    with pytest.raises(ValueError, match=r"unknown experiment 'table9'.*'table1'"):
        registry.get("table9")


def _section(name):
    def build(protocol, cells, out_dir, info):
        section = Section(name, f"the {name} experiment")
        section.add(f"{name} built from {len(cells)} cells")
        return section

    return build


@pytest.fixture
def scratch_registry(monkeypatch):
    """The real experiments plus whatever a test registers, dropped afterwards."""
    experiments()  # registers the studies first
    monkeypatch.setattr(registry, "_EXPERIMENTS", dict(registry._EXPERIMENTS))


def test_registering_twice_is_refused(scratch_registry):
    plan, section = (lambda p: []), _section("x")
    with pytest.raises(ValueError, match="'table1' is registered twice"):
        register(Experiment("table1", 999, plan, section))
    with pytest.raises(ValueError, match="'table1' and 'clash' share position 10"):
        register(Experiment("clash", 10, plan, section))


def test_a_new_experiment_is_one_registration_with_its_hooks(scratch_registry, tmp_path):
    drawn = []

    def missing(protocol):
        raise FileNotFoundError("no such data here")

    register(
        Experiment(
            "extra",
            11,
            lambda protocol: [],
            _section("extra"),
            after_cells=lambda runner, protocol, out, force: drawn.append((out, force)),
        )
    )
    register(Experiment("needs_data", 12, missing, _section("needs_data"), skip_without_data=True))
    assert list(experiments())[:5] == ["real_test", "table1", "extra", "needs_data", "table1_keep"]
    protocol = quick_protocol()
    report, _ = run_experiments(
        ["needs_data", "extra"], tmp_path, protocol, progress=False, log=lambda _: None
    )
    assert drawn == [(tmp_path, False)]  # worker 0 ran the hook once, after the cells
    status = json.loads((tmp_path / "protocols.json").read_text())
    assert status["extra"]["status"] == "done"
    assert status["needs_data"]["status"] == "skipped: no such data here"
    text = report.read_text()
    assert "`needs_data`: skipped: no such data here" in text and "extra built from 0 cells" in text
    assert text.index("## the extra experiment") < text.index("## the needs_data experiment")
    # Alone, a missing input is the run's error, not a skip.
    with pytest.raises(FileNotFoundError, match="no such data here"):
        run_experiments(["needs_data"], tmp_path, protocol, progress=False, log=lambda _: None)
