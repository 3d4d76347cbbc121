"""Print buddydrone's package graph: which top-level package imports which, and how often.

Run from the repository root (or any checkout: ``--root``)::

    python tools/package_graph.py            # package -> package, with module-level import counts
    python tools/package_graph.py --modules  # every cross-package module import

Why grimp: it is the graph import-linter checks (``lint-imports``, run by
tests/test_architecture.py), so what this prints is what the contracts judge.
Imports inside functions count too.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import grimp

PACKAGES = ("mission", "controllers", "perception", "flightstack", "sitl")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parent.parent)
    parser.add_argument("--modules", action="store_true", help="list each cross-package module import")
    args = parser.parse_args()
    sys.path.insert(0, str(args.root))
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    edges: Counter[tuple[str, str]] = Counter()
    pairs: list[tuple[str, str]] = []
    for module in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(module)):
            a, b = module.split(".")[0], imported.split(".")[0]
            if a != b:
                edges[(a, b)] += 1
                pairs.append((module, imported))
    for (a, b), n in sorted(edges.items()):
        print(f"{a:12s} -> {b:12s} {n:3d}")
    if args.modules:
        for module, imported in pairs:
            print(f"  {module} -> {imported}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
