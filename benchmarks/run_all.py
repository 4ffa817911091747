"""Run every benchmarks/bench_*.py, then summarise every goal met or missed; exit 1 if any was missed.

Each script runs to the end in its own process (a missed goal no longer stops the others); its output
is streamed as it comes. A script that fails without reporting its goals counts as a miss.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from _common import arguments

HERE = Path(__file__).resolve().parent
GOAL = re.compile(r"^\s*goal (.+?): (.+) (met|MISSED)\s*$")


def main() -> int:
    arguments(__doc__)
    scripts = sorted(HERE.glob("bench_*.py"))
    rows: list[tuple[str, str, str, bool]] = []
    failed: list[tuple[str, int]] = []
    for script in scripts:
        print(f"== {script.relative_to(HERE.parent)}", flush=True)
        proc = subprocess.Popen([sys.executable, str(script)], cwd=HERE.parent, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, bufsize=1)
        assert proc.stdout is not None
        seen = 0
        for line in proc.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            m = GOAL.match(line)
            if m:
                rows.append((script.name, m.group(1), m.group(2), m.group(3) == "met"))
                seen += 1
        rc = proc.wait()
        missed_here = any(not ok for name, _, _, ok in rows if name == script.name)
        if rc != 0 and not missed_here:
            failed.append((script.name, rc))  # crashed or failed an agreement check, not a goal
        print(flush=True)

    print("== summary of goals across scripts")
    for name, goal, value, ok in rows:
        print(f"  {'met   ' if ok else 'MISSED'}  {name}: {goal}: {value}")
    for name, rc in failed:
        print(f"  FAILED  {name}: exit status {rc} (see its output above)")
    n_missed = sum(not ok for *_, ok in rows)
    print(f"{len(rows) - n_missed} of {len(rows)} goals met in {len(scripts)} scripts"
          + (f"; {n_missed} missed" if n_missed else "") + (f"; {len(failed)} script(s) failed" if failed else ""))
    return 1 if n_missed or failed else 0


if __name__ == "__main__":
    sys.exit(main())
