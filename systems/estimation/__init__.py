"""Estimation (DESIGN §6): the disturbance observer's design and its system, and the fault monitor on its innovation."""
