"""What the GMR benchmarks share (bench/gmr.py, bench/tpgmr.py): interleaved timing of
several functions, the machine and BLAS they ran on, and the result file."""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info


def timed(fns: dict[str, Callable[[], object]], *, target_s: float, repeats: int,
          min_loops: int = 1) -> dict[str, dict[str, float]]:
    """Seconds per call of each function: best, median and p90 over ``repeats`` batches of
    about ``target_s``. The batches of the different functions are interleaved, so a load
    change on a shared machine hits all of them alike and their ratios stay fair."""
    loops = {}
    for name, fn in fns.items():
        fn()  # warm up
        t0 = time.perf_counter()
        fn()
        loops[name] = max(min_loops, int(target_s / max(time.perf_counter() - t0, 1e-7)))
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(loops[name]):
                fn()
            samples[name].append((time.perf_counter() - t0) / loops[name])
    return {name: {"best_s": float(min(v)), "median_s": float(np.median(v)),
                   "p90_s": float(np.percentile(v, 90)), "loops": loops[name],
                   "repeats": repeats} for name, v in samples.items()}


def machine() -> dict[str, object]:
    """The machine, for a result file. A shared machine: other work running alongside
    inflates absolute times (interleaved batches keep the ratios fair), hence the load."""
    return {"platform": platform.platform(), "processor": platform.processor(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "load_average_1_5_15": list(os.getloadavg())}


def blas() -> list[dict[str, object]]:
    """The BLAS libraries loaded, their thread counts and versions."""
    return [{k: i.get(k) for k in ("internal_api", "num_threads", "version")}
            for i in threadpool_info()]


def write_result(out: Path, result: dict[str, object]) -> int:
    """Write ``result`` as JSON to ``out``; the exit status: 0 when every one of its
    ``checks`` passed, else 1."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    checks = result["checks"]
    assert isinstance(checks, dict)
    return 0 if all(checks.values()) else 1
