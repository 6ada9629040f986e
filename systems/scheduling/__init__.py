"""The sampling schedule along the path (DESIGN §9): segments of (T_s, N) on one base tick, the PTC across switches, the automatic schedule and its error prediction."""
