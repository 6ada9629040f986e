"""The benchmark of multirate-arm (``multirate-arm bench``; ``python benchmarks/run.py``).

Outside the product packages: ``bench`` times the flagship diagram, per-event costs and sweep
throughput; ``numpy_baseline`` is the same closed loop as a hand-written numpy loop, the
reference Drake is timed against. See ``benchmarks/README.md``.
"""
