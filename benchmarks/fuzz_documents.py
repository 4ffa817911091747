"""The hostile-document campaign: N mutants of the conformance corpus (default 10,000, fixed seed).

Counts what must stay zero: validate raising, validation over 2 s, INTERNAL_CHECK_ERROR, documents that
validate clean but that load or save refuse or crash on, temporary files left behind; and prints the
slowest case and the peak memory (RSS). Usage: python benchmarks/fuzz_documents.py [N] [SEED]
(``make fuzz``). ``tests/test_hostile.py`` runs a slice of the same corpus in ``make test``.
"""

from __future__ import annotations

import collections
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import arguments  # noqa: E402

import myosolid as ms  # noqa: E402
from myosolid import _validate as V  # noqa: E402
from tests.hostile import mutants  # noqa: E402


def main(n: int = 10_000, seed: int = 0) -> int:
    counts = collections.Counter()
    first: dict = {}
    slowest = (0.0, "")
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        src, out = folder / "m.myosolid.json", folder / "out.myosolid.json"
        t0 = time.perf_counter()
        for k, (label, data) in enumerate(mutants(n, seed), 1):
            t = time.perf_counter()
            try:
                report = V.validate_bytes(data)
            except Exception as exc:  # noqa: BLE001 - counted, that is the point
                counts["validate raised"] += 1
                first.setdefault("validate raised", f"{label}: {type(exc).__name__}: {exc}")
                continue
            dt = time.perf_counter() - t
            slowest = max(slowest, (dt, label))
            if dt > 2.0:
                counts["over 2 s"] += 1
            if "INTERNAL_CHECK_ERROR" in report.codes():
                counts["INTERNAL_CHECK_ERROR"] += 1
                first.setdefault("INTERNAL_CHECK_ERROR", label)
            counts["valid" if report.valid else "refused"] += 1
            src.write_bytes(data)
            try:
                muscle = ms.load(src)
                ms.save(muscle, out)
            except ms.MyosolidError:
                if report.valid:
                    counts["valid but load/save refused"] += 1
                    first.setdefault("valid but load/save refused", label)
            except Exception as exc:  # noqa: BLE001
                counts["load/save crashed"] += 1
                first.setdefault("load/save crashed", f"{label}: {type(exc).__name__}: {exc}")
            if k % 1000 == 0:
                print(f"[{k}/{n}] {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
        left = sorted(p.name for p in folder.iterdir() if p.name not in (src.name, out.name))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{n} hostile documents (seed {seed}): {counts['valid']} valid, {counts['refused']} refused with codes")
    for key in ("validate raised", "over 2 s", "INTERNAL_CHECK_ERROR", "valid but load/save refused",
                "load/save crashed"):
        print(f"  {key}: {counts[key]}" + (f" (first: {first[key]})" if key in first else ""))
    print(f"  temporary files left: {len(left)}")
    print(f"  slowest validation: {slowest[0]:.2f} s ({slowest[1][:100]})")
    print(f"  peak memory: {rss:.0f} MiB")
    bad = sum(counts[k] for k in ("validate raised", "over 2 s", "INTERNAL_CHECK_ERROR",
                                  "valid but load/save refused", "load/save crashed")) + len(left)
    return 1 if bad else 0


if __name__ == "__main__":
    def _options(p):
        p.add_argument("n", nargs="?", type=int, default=10_000, help="mutants (default 10000)")
        p.add_argument("seed", nargs="?", type=int, default=0, help="seed (default 0)")

    args = arguments(__doc__, extra=_options)
    sys.exit(main(args.n, args.seed))
