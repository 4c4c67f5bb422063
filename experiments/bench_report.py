"""Write BENCHMARKS.md's generated sections from the committed raw benchmark JSON
(``jaxdem.benchmarks``).

    python -m experiments.bench_report [--bench experiments/results/bench] [--doc experiments/BENCHMARKS.md]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from jaxdem.benchmarks import render


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", default="experiments/results/bench")
    ap.add_argument("--doc", default="experiments/BENCHMARKS.md")
    a = ap.parse_args(argv)
    doc = Path(a.doc)
    doc.write_text(render(doc.read_text(), Path(a.bench)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
