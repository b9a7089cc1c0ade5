"""Where things live: the package's installed files, the shared real data beside the checkout
and the project cache.

Run from a source checkout (``package.xml`` beside the package, as with ``pip install -e`` or
``colcon build --symlink-install``) the files come from the checkout. Installed elsewhere (a
plain ``colcon build``, a wheel) they come from the package's share directory in the ament
index, where ``setup.py``'s ``data_files`` put them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE_NAME = "dadt_ros"
INTERFACES_PACKAGE = "dadt_interfaces"  # installed beside vision_msgs in the same share/
PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent  # the checkout when running from one (see in_checkout)


class InstallError(FileNotFoundError):
    """An installed file that neither the checkout nor the ament index has."""


def in_checkout() -> bool:
    """Whether this code runs from a source checkout rather than an installed copy."""
    return (REPO_DIR / "package.xml").is_file() and (REPO_DIR / "setup.py").is_file()


def _installed_share(package: str) -> Path:
    """``share/<package>`` of an installed package: from the ament index (a sourced workspace
    or ROS installation), else under this interpreter's prefix, where a plain ``pip install``
    puts ``setup.py``'s data files."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )

        return Path(get_package_share_directory(package))
    except (ImportError, PackageNotFoundError) as exc:
        beside_python = Path(sys.prefix) / "share" / package
        if (beside_python / "package.xml").is_file():
            return beside_python
        raise InstallError(
            f"{package} is neither in the ament index (AMENT_PREFIX_PATH: source the "
            f"workspace's install/setup.bash) nor in {beside_python} ({exc})"
        ) from exc


def share_dir() -> Path:
    """The root of config/, launch/, rviz/ and bags/: the checkout or ``share/dadt_ros``."""
    return REPO_DIR if in_checkout() else _installed_share(PACKAGE_NAME)


def config_dir() -> Path:
    """Node parameter files, model configs and the Fast DDS profile."""
    return share_dir() / "config"


def interfaces_root() -> Path:
    """The directory holding ``<package>/msg/*.msg`` of the interface packages: the checkout's
    ``interfaces/``, else the ``share/`` dadt_interfaces was installed into (which holds the
    others too only in a merged install: see :func:`interface_msg_dir`)."""
    if in_checkout():
        return REPO_DIR / "interfaces"
    return _installed_share(INTERFACES_PACKAGE).parent


def interface_msg_dir(package: str) -> Path:
    """The ``msg/`` directory of interface package ``package``: in the checkout's
    ``interfaces/``, else in the package's own share directory (colcon installs each package
    into a prefix of its own by default)."""
    if in_checkout():
        return REPO_DIR / "interfaces" / package / "msg"
    return _installed_share(package) / "msg"


def shared_data_dir() -> Path:
    """``$DADT_SHARED_DATA`` or ``../shared/data`` beside the repository (may not exist)."""
    env = os.environ.get("DADT_SHARED_DATA")
    return Path(env) if env else REPO_DIR.parent / "shared" / "data"


def cache_dir() -> Path:
    """``$DADT_CACHE``, else ``$ROS_HOME/dadt`` (``~/.ros/dadt``, where ROS 2 keeps a user's
    logs): extracted archives, built artefacts, bringup runs. Created on first use."""
    env = os.environ.get("DADT_CACHE")
    if env:
        path = Path(env).expanduser()
    else:
        ros_home = os.environ.get("ROS_HOME")
        path = (Path(ros_home).expanduser() if ros_home else Path.home() / ".ros") / "dadt"
    path.mkdir(parents=True, exist_ok=True)
    return path
