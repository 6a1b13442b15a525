"""Rebuild the benchmark's reference maps (DESIGN §4; cached in $HALO_BENCH_DIR or ~/.cache/halo_addon/bench).

Run: ``.venv/bin/python scripts/build_reference.py [--scenes S1,S2] [--keep]`` (default: rebuild all).
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from halo_addon.bench.__main__ import main  # noqa: E402

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--keep" in args:
        args.remove("--keep")
    else:
        args.append("--rebuild")
    sys.exit(main(["reference", *args]))
