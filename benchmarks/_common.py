"""Shared helpers for the benchmarks: medians of repeated runs, machine and version report, goal lines."""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from importlib import metadata


def median_time(fn, *, repeat: int = 7, number: int = 1, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeat`` runs of ``number`` calls each."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t) / number)
    return statistics.median(samples)


def header(title: str, packages: list[str]) -> None:
    print(f"# {title}")
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    print(f"machine: {cpu}; {os.cpu_count()} logical cores; Python {sys.version.split()[0]} on {platform.system()}")
    vers = []
    for p in packages:
        try:
            vers.append(f"{p} {metadata.version(p)}")
        except metadata.PackageNotFoundError:
            vers.append(f"{p} (absent)")
    print("versions: " + ", ".join(vers))
    print("single thread (numba and BLAS limited to one thread); medians of repeated runs\n")


class Goals:
    """Collects goal checks and prints a summary line; exit status 1 if any goal was missed."""

    def __init__(self) -> None:
        self.results: list[tuple[str, bool]] = []

    def check(self, name: str, value: float, goal: float, unit: str = "x", higher_is_better: bool = True) -> None:
        ok = value >= goal if higher_is_better else value <= goal
        rel = ">=" if higher_is_better else "<="
        print(f"  goal {name}: {value:.3g}{unit} (goal {rel} {goal:g}{unit}) {'met' if ok else 'MISSED'}")
        self.results.append((name, ok))

    def finish(self) -> int:
        missed = [n for n, ok in self.results if not ok]
        print(f"\n{len(self.results) - len(missed)} of {len(self.results)} goals met" +
              (f"; missed: {', '.join(missed)}" if missed else ""))
        return 1 if missed else 0


def single_thread() -> None:
    """Limit BLAS and numba to one thread (call before importing numpy)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def arguments(doc: str | None, argv=None, extra=None):
    """The script's command line: ``--help`` prints its docstring (goals and method); ``extra(parser)`` adds options."""
    import argparse
    first, _, rest = (doc or "").strip().partition("\n")
    parser = argparse.ArgumentParser(description=first, epilog=rest.strip() or None,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    if extra is not None:
        extra(parser)
    return parser.parse_args(argv)
