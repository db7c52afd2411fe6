"""Run every benchmark module, or those named: ``python -m bench [capture solve ...]``;
``python -m bench figures [--list] [KEY ...]`` measures every figure README.md and docs/ quote
(bench/figures.py).

Modules with ``DEFAULT = False`` (long ones: ``scaling``) run only when named.

Each prints ratios against a baseline measured in the same run plus the absolute figures.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import time
from pathlib import Path


def main(argv: list[str]) -> int:
    if argv[:1] == ["figures"]:
        from bench import figures

        return figures.main(argv[1:])
    here = Path(__file__).parent
    names = sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_"))
    if argv:
        names = [n for n in names if n.removeprefix("bench_") in argv or n in argv]
    for name in names:
        mod = importlib.import_module(f"bench.{name}")
        if not argv and not getattr(mod, "DEFAULT", True):
            print(f"== {name}: not in the default run (python -m bench {name.removeprefix('bench_')})",
                  flush=True)
            continue
        print(f"== {name}", flush=True)
        start = time.perf_counter()
        mod.main()
        print(f"== {name} done in {time.perf_counter() - start:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
