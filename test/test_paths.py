"""Where dadt_ros finds its files: the checkout when it runs from one, else the ament index;
and the cache: $DADT_CACHE, else $ROS_HOME/dadt, else ~/.ros/dadt."""

from __future__ import annotations

import pytest

from dadt_ros import paths


def test_cache_follows_dadt_cache_then_ros_home_then_home(tmp_path, monkeypatch):
    monkeypatch.setenv("DADT_CACHE", str(tmp_path / "given"))
    assert paths.cache_dir() == tmp_path / "given" and (tmp_path / "given").is_dir()
    monkeypatch.delenv("DADT_CACHE")
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "roshome"))
    assert paths.cache_dir() == tmp_path / "roshome" / "dadt"
    monkeypatch.delenv("ROS_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert paths.cache_dir() == tmp_path / "home" / ".ros" / "dadt"


def test_a_checkout_uses_its_own_files():
    assert paths.in_checkout()
    assert paths.share_dir() == paths.REPO_DIR
    assert (paths.config_dir() / "inference_node.yaml").is_file()
    assert (paths.interface_msg_dir("dadt_interfaces") / "ModelUpdate.msg").is_file()


def fake_prefix(root, *packages):
    """An install prefix as colcon leaves it: an ament index entry and a share/ per package."""
    for package in packages:
        index = root / "share" / "ament_index" / "resource_index" / "packages"
        index.mkdir(parents=True, exist_ok=True)
        (index / package).write_text("")
        (root / "share" / package / "msg").mkdir(parents=True)
    return root


def test_an_installed_copy_uses_the_ament_index(tmp_path, monkeypatch):
    pytest.importorskip("ament_index_python")
    monkeypatch.setattr(paths, "in_checkout", lambda: False)
    ros = fake_prefix(tmp_path / "install" / "dadt_ros", "dadt_ros")
    msgs = fake_prefix(tmp_path / "install" / "dadt_interfaces", "dadt_interfaces")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{ros}:{msgs}")
    assert paths.share_dir() == ros / "share" / "dadt_ros"
    assert paths.config_dir() == ros / "share" / "dadt_ros" / "config"
    assert paths.interface_msg_dir("dadt_interfaces") == msgs / "share" / "dadt_interfaces" / "msg"
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(msgs))
    monkeypatch.setattr(paths.sys, "prefix", str(tmp_path / "venv"))
    with pytest.raises(paths.InstallError, match="source the workspace"):
        paths.share_dir()


def test_a_pip_installed_copy_uses_its_prefix(tmp_path, monkeypatch):
    """pip puts data_files under sys.prefix, which no ament index lists."""
    monkeypatch.setattr(paths, "in_checkout", lambda: False)
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path / "nothing"))
    share = tmp_path / "venv" / "share" / "dadt_ros"
    share.mkdir(parents=True)
    (share / "package.xml").write_text("<package/>")
    monkeypatch.setattr(paths.sys, "prefix", str(tmp_path / "venv"))
    assert paths.share_dir() == share
