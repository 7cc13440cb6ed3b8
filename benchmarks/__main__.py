"""``python -m benchmarks run ...``: see :mod:`benchmarks.suite`."""

from __future__ import annotations

from .suite import main

if __name__ == "__main__":
    raise SystemExit(main())
