"""Wiring a scenario: the arm, the controllers from the configuration, the scenario diagrams and their simulation."""
