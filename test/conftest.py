"""Shared fixtures: real data beside the checkout, and a private DDS domain per ROS test."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

from dadt_ros.data.shared_data import SharedDataMissing, kitti_0005_root, kitti_0005_test_root
from dadt_ros.paths import REPO_DIR, shared_data_dir

# One compute thread per process: tests start node subprocesses beside themselves, and OpenMP
# threads spinning at barriers on an oversubscribed 2-core machine run many times slower.
os.environ.setdefault("OMP_NUM_THREADS", "1")

# The tests' cache stays in the checkout (shared extracted data), not in ~/.ros/dadt.
os.environ.setdefault("DADT_CACHE", str(REPO_DIR / ".cache"))

# DDS must never leave this machine (DEVELOPERS.md, network rule).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "0")

_domain_ids = itertools.count(10 + (os.getpid() % 50) * 4)


@pytest.fixture(autouse=True)
def _compute_choices_restored():
    """``dadt`` commands run in-process set the device and precision for the whole process: put
    them back, so that one test's ``--device``/``--precision`` never moves the next test's
    models (on a GPU machine ``auto`` would otherwise leave every later test on the GPU)."""
    from dadt_ros.compute import device, options, precision

    saved = (options.current_options(), device.current_device(), precision.precision_override())
    yield
    options.set_current_options(saved[0])
    device.set_current_device(saved[1])
    precision.set_precision_override(saved[2])


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; tests that need it skip with a clear message when it is absent."""
    root = shared_data_dir()
    if not root.is_dir():
        pytest.skip(f"real data not found at {root} (set DADT_SHARED_DATA or place ../shared/data)")
    return root


@pytest.fixture(scope="session")
def kitti_0005(shared_data: Path) -> Path:
    """Root (holding ``training/``) of the 132 labelled KITTI 0005 frames, extracted once to the cache."""
    try:
        return kitti_0005_root()
    except SharedDataMissing as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def kitti_0005_test(shared_data: Path) -> Path:
    """Root of KITTI 0005's test split (frames 132-153, ``ImageSets/test.txt``): score only."""
    try:
        return kitti_0005_test_root()
    except SharedDataMissing as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def kitti_sample(shared_data: Path) -> Path:
    root = shared_data / "kitti_object_sample"
    if not (root / "training" / "velodyne").is_dir():
        pytest.skip(f"{root} not found")
    return root


@pytest.fixture(scope="session")
def nuscenes_frame(shared_data: Path) -> Path:
    files = sorted((shared_data / "nuscenes").glob("*.pcd.bin"))
    if not files:
        pytest.skip("no nuScenes .pcd.bin in shared data")
    return files[0]


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> int:
    """A ROS_DOMAIN_ID of this test's own, exported to the process and its children."""
    # 1..230: the counter starts at a pid-dependent offset and may wrap, and domain 0 (the
    # default every stray process uses) is refused by the harness
    domain = 1 + next(_domain_ids) % 230
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return domain


@pytest.fixture(autouse=True)
def _restore_compute_settings():
    """Commands run in-process set torch's threads and the precision override for the whole
    process (as a command should); put them back so tests do not depend on their order."""
    import torch

    from dadt_ros.compute import options, precision

    threads, override, current = (
        torch.get_num_threads(),
        precision.precision_override(),
        options.current_options(),
    )
    yield
    torch.set_num_threads(threads)
    precision.set_precision_override(override)
    options.set_current_options(current)
