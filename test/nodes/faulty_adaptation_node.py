"""The adaptation node with a fault hook in its frame writer: while the file named by
``$DADT_FAULT_DISK_FULL`` exists, writing a frame fails with ENOSPC, as on a full disk. Run as
``python test/nodes/faulty_adaptation_node.py --ros-args ...`` (used by test_faults_disk.py)."""

from __future__ import annotations

import errno
import io
import os
import sys
from pathlib import Path

from dadt_ros.runtime import frame_buffer

_FLAG = Path(os.environ["DADT_FAULT_DISK_FULL"])
_write = frame_buffer.write_frame_file


def _write_unless_full(file, frame) -> None:
    if not _FLAG.exists():
        _write(file, frame)
        return
    whole = io.BytesIO()
    _write(whole, frame)
    file.write(whole.getvalue()[: whole.tell() // 2])  # the disk fills half way through
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


frame_buffer.write_frame_file = _write_unless_full

if __name__ == "__main__":
    from dadt_ros.nodes.adaptation_node import main

    sys.exit(main())
