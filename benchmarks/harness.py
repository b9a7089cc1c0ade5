"""What every benchmark shares: its command line, timing, percentiles, the CPU line and JSON.

The benchmarks are modules of the ``benchmarks`` package, run from the checkout root (which puts
both ``benchmarks`` and ``dadt_ros`` on the import path, no ``sys.path`` edit needed)::

    .venv/bin/python -m benchmarks.inference --help

A new benchmark ``benchmarks/<name>.py`` is written so::

    from benchmarks.harness import cpu_line, format_ms, parser, summary_ms, time_calls, write_json

    def main(argv: list[str] | None = None) -> int:
        args = parser(__doc__).parse_args(argv)   # adds --json PATH
        print(cpu_line())
        seconds = time_calls(lambda: work(), repeats=20, warmup=2)
        print(f"work  {format_ms(seconds)}")
        write_json(args.json, {"work_ms": summary_ms(seconds)})   # no-op without --json
        return 0

    if __name__ == "__main__":
        raise SystemExit(main())

The API:

- :func:`parser` an ``ArgumentParser`` described by the module docstring's first paragraph,
  with ``--json PATH`` (write the result there too);
- :func:`time_calls` seconds per call of a function (after warm-up calls);
  :class:`Stopwatch` times a block (``with Stopwatch() as watch: ...; watch.seconds``);
- :func:`percentile` one percentile of seconds (or anything), NaN for no samples;
  :func:`summary_ms` n, min, p50, p95, max and mean in milliseconds;
  :func:`format_ms` the same as one printed line (``p50 12.3 ms  p95 ...``);
- :func:`cpu_info` / :func:`cpu_line` the machine the numbers come from: CPU model, usable
  cores, torch's kernel ISA (``ATEN_CPU_CAPABILITY``), native bf16 and the oneDNN ISA cap;
- :func:`write_json` the result with ``cpu_info()`` added under ``"cpu"``.

Only the standard library and numpy are imported at module level; torch is imported by
:func:`cpu_info` only, so benchmarks of torch-free code stay torch-free until they ask for it.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

__all__ = [
    "Stopwatch",
    "cpu_info",
    "cpu_line",
    "format_ms",
    "parser",
    "percentile",
    "summary_ms",
    "time_calls",
    "write_json",
]


def parser(doc: str | None, *, json_option: bool = True) -> argparse.ArgumentParser:
    """An argument parser described by the first paragraph of ``doc`` (the module docstring).

    With ``json_option`` it has ``--json PATH`` (``args.json``: a ``Path`` or None), which
    :func:`write_json` takes as it is.
    """
    description = (doc or "").strip().split("\n\n")[0]
    result = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    if json_option:
        result.add_argument("--json", type=Path, help="write the result here too, as JSON")
    return result


class Stopwatch:
    """Wall-clock seconds of a ``with`` block (``time.perf_counter``), in ``seconds``."""

    def __init__(self) -> None:
        """A stopwatch not started yet (``seconds`` is 0 until its block ends)."""
        self.seconds = 0.0
        self._start = 0.0

    def __enter__(self) -> Stopwatch:
        """Start timing."""
        self._start = time.perf_counter()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        """Stop timing; exceptions pass through."""
        self.seconds = time.perf_counter() - self._start


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 1) -> list[float]:
    """Seconds of each of ``repeats`` calls of ``fn``, after ``warmup`` untimed calls."""
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    for _ in range(warmup):
        fn()
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        seconds.append(time.perf_counter() - start)
    return seconds


def percentile(values: Sequence[float] | np.ndarray, q: float) -> float:
    """The ``q``-th percentile (numpy's linear interpolation); NaN when there are no values."""
    array = np.asarray(values, dtype=float)
    return float(np.percentile(array, q)) if array.size else math.nan


def summary_ms(seconds: Sequence[float] | np.ndarray) -> dict[str, float]:
    """``n``, ``min``, ``p50``, ``p95``, ``max`` and ``mean`` of samples in seconds, as ms."""
    ms = np.asarray(seconds, dtype=float) * 1e3
    if not ms.size:
        nan = math.nan
        return {"n": 0, "min": nan, "p50": nan, "p95": nan, "max": nan, "mean": nan}
    return {
        "n": int(ms.size),
        "min": float(ms.min()),
        "p50": percentile(ms, 50),
        "p95": percentile(ms, 95),
        "max": float(ms.max()),
        "mean": float(ms.mean()),
    }


def format_ms(
    seconds: Sequence[float] | np.ndarray, keys: Sequence[str] = ("p50", "p95", "min")
) -> str:
    """One line of :func:`summary_ms`'s ``keys``, e.g. ``p50   12.3 ms  p95   14.0 ms ...``."""
    summary = summary_ms(seconds)
    return "  ".join(f"{key} {summary[key]:7.1f} ms" for key in keys)


def cpu_info() -> dict[str, object]:
    """The CPU under the numbers, as PyTorch sees it (``dadt_ros.compute.cpu.probe_cpu``)."""
    from dadt_ros.compute.cpu import probe_cpu  # torch is imported here, not with the harness

    return probe_cpu().as_dict()


def cpu_line() -> str:
    """:func:`cpu_info` as one printed line: model, cores, torch ISA, native bf16, oneDNN cap."""
    info = cpu_info()
    return (
        f"cpu: {info['model_name']}; {info['cores']} usable cores; torch capability "
        f"{info['capability']}, native bf16 {info['native_bf16']}, "
        f"ONEDNN_MAX_CPU_ISA {info['onednn_max_isa'] or '-'}"
    )


def write_json(path: Path | None, result: dict[str, Any]) -> None:
    """Write ``result`` with ``"cpu": cpu_info()`` added to ``path``; nothing when it is None.

    NaN becomes ``null``, so that the file is strict JSON.
    """
    if path is None:
        return
    document = {**result, "cpu": cpu_info()}
    path.write_text(json.dumps(_finite(document), indent=1) + "\n", encoding="utf-8")


def _finite(value: Any) -> Any:
    """``value`` with NaN and infinite floats replaced by None, nested containers included."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(item) for item in value]
    return value
