"""The processes of a bringup: each child in a session of its own (a Ctrl-C reaches only the
bringup, which stops the children in order), output to ``<work dir>/logs/<name>.log``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dadt_ros.paths import config_dir

STOP_TIMEOUT_S = 20.0
TAIL_LINES = 20  # kept for the error message of a child that failed


def network_env(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (``os.environ``) with the project's DDS defaults where unset: discovery on this
    host only, Fast DDS with the shared-memory profile of ``config/fastdds_shm.xml``."""
    env = dict(os.environ if base is None else base)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    profile = config_dir() / "fastdds_shm.xml"
    if profile.is_file():
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
    env["PYTHONUNBUFFERED"] = "1"
    return env


#: Relative topic names the nodes may use, mapped to the names bringup replays, records and
#: watches. A rule only applies to a name that resolves to its left side (here /points, ...),
#: so nodes that already use these absolute names are unchanged.
TOPIC_REMAPS = {
    "points": "/points",
    "labels": "/labels",
    "detections": "/dadt/detections",
    "markers": "/dadt/markers",
    "model_update": "/dadt/model_update",
}


def node_argv(module: str, params: list[Path], overrides: dict[str, Any]) -> list[str]:
    """``python -m dadt_ros.nodes.MODULE --ros-args`` with the topic remaps, parameter files and
    overrides."""
    argv = [sys.executable, "-m", f"dadt_ros.nodes.{module}", "--ros-args"]
    for name, target in TOPIC_REMAPS.items():
        argv += ["-r", f"{name}:={target}"]
    for path in params:
        argv += ["--params-file", str(path)]
    for name, value in overrides.items():
        argv += ["-p", f"{name}:={value}"]
    return argv


class Child:
    """A subprocess in its own session; its output goes to ``log_path`` (the last lines are
    kept for the message when it fails)."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log_path: Path) -> None:
        self.name, self.argv = name, argv
        self._tail: deque[str] = deque(maxlen=TAIL_LINES)
        self._lock = threading.Lock()
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = log_path.open("w", encoding="utf-8")
        self.log_path = log_path
        self.proc = subprocess.Popen(
            argv,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read, name=f"{name}-output", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            self._log.flush()
            with self._lock:
                self._tail.append(line.rstrip("\n"))

    @property
    def code(self) -> int | None:
        """The process's exit code, or None while it runs."""
        return self.proc.poll()

    def tail(self, count: int = 5) -> str:
        """The last ``count`` lines it wrote (for a person reading an error)."""
        with self._lock:
            return "\n".join(list(self._tail)[-count:])

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> int:
        """SIGINT, then SIGKILL after ``timeout``; the exit code (negative: the signal)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._reader.join(5.0)
        self._log.close()
        return self.proc.returncode
