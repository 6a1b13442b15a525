"""Benchmarks of halo_addon (development only: kept out of the extension zip).

``python -m halo_addon.bench <command>``:

- ``tables`` — 3-D table bake time, size, cached reload, tracer throughput (issue 2 §5);
- ``renderer`` — the renderer column of DESIGN §4's target table (issue 3 §8);
- ``speed-accuracy`` — every method on S1–S6, JSON + log–log PNG + markdown (issue 5 §1);
- ``reference`` — build the cached reference maps (issue 5 §2; also ``scripts/build_reference.py``).

matplotlib is a development dependency of this package only.
"""
