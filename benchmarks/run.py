"""Run the multirate-arm benchmark: ``python benchmarks/run.py [--out FILE.json] [--quick]``.

A thin wrapper around ``multirate_arm.benchmarks.bench`` (the same as
``multirate-arm bench``); see benchmarks/README.md for what it measures.
"""

import sys

from multirate_arm.benchmarks.bench import main

if __name__ == "__main__":
    sys.exit(main())
