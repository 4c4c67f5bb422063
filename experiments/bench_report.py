"""Write BENCHMARKS.md's generated sections from the committed raw benchmark JSON
(``jaxdem.benchmarks``), and the ones the README carries (its drum table) in place.

    python -m experiments.bench_report [--bench experiments/results/bench] [--doc experiments/BENCHMARKS.md] \
        [--readme README.md]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from jaxdem.benchmarks import render


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", default="experiments/results/bench")
    ap.add_argument("--doc", default="experiments/BENCHMARKS.md")
    ap.add_argument("--readme", default="README.md", help="sections it already marks are rewritten, no others added")
    a = ap.parse_args(argv)
    doc = Path(a.doc)
    doc.write_text(render(doc.read_text(), Path(a.bench)))
    readme = Path(a.readme)
    if readme.exists():
        readme.write_text(render(readme.read_text(), Path(a.bench), append=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
