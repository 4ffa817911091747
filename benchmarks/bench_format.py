"""Validation speed (issue: format 1.0): a document with a 20x24x40 cubic lattice in under 200 ms."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from _common import Goals, arguments, header, median_time, single_thread

single_thread()

import numpy as np  # noqa: E402

import myosolid as ms  # noqa: E402
from myosolid._validate import validate_file  # noqa: E402


def main() -> int:
    arguments(__doc__)
    header("Myosolid format benchmark: validating a 20x24x40 lattice", ["myosolid", "numpy", "jsonschema"])
    goals = Goals()
    s = ms.cylinder(25.0, 300.0, shape=(20, 24, 40), degree=3)
    rng = np.random.default_rng(0)
    cp = s.control_points + rng.normal(scale=0.05, size=s.control_points.shape)
    cp[0] = cp[0, :1]
    s = s.with_control_points(cp)
    g = [b.maxima() for b in s.bases]
    params = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    muscle = ms.Muscle(solids={"whole": ms.SolidRecord("whole", s, fibre_group="whole", sample_parameters=params,
                                                       sample_points=s.evaluate(params))},
                       muscle={"name": "benchmark"}, frame={"description": "synthetic benchmark frame"},
                       provenance={"method": "synthetic", "license": "CC0-1.0"})
    with tempfile.TemporaryDirectory() as d:
        path = ms.save(muscle, Path(d) / "big.myosolid.json")
        size = path.stat().st_size
        report = validate_file(path)
        assert report.valid, report.to_json()
        t_default = median_time(lambda: validate_file(path), repeat=7)
        t_load = median_time(lambda: ms.load(path), repeat=5)
        t_cert = median_time(lambda: validate_file(path, certify="all"), repeat=3)
        codes = sorted(set(report.codes()))
    print(f"document: {size / 1e6:.2f} MB, {s.n_control_points} control points and as many samples")
    print(f"validate (default: det J sampled over the certificate budget; issues {codes}): {t_default * 1e3:.1f} ms")
    print(f"load (validate + build the solids): {t_load * 1e3:.1f} ms")
    print(f"validate with the full det J certificate (--certify all): {t_cert * 1e3:.0f} ms")
    goals.check("validation time of a 20x24x40 document", t_default * 1e3, 200.0, unit=" ms", higher_is_better=False)
    return goals.finish()


if __name__ == "__main__":
    sys.exit(main())
