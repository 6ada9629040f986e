"""The controllers' mathematics of the arm (DESIGN §3): the linear model, ZOH discretization and lifting, loop analysis. Plain functions on numpy arrays."""
