"""Studies beyond one run: sweep, Monte Carlo, reproduce (the paper's experiments), loop analysis."""
