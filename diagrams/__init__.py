"""Diagram wiring, scenarios, configuration and the command line of multirate-arm."""
