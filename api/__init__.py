"""multirate-arm: multirate control of flexible-joint robot arms, simulated with Drake.

The Python API (imports are lazy: ``import multirate_arm`` loads neither Drake nor matplotlib)::

    import multirate_arm as mra
    run = mra.simulate("mr_ff_observer", **{"timing.Ts": 0.001})   # a Run: run["q1"], run.t, run.metrics
    built = mra.build("mr_ff_observer")                             # diagram, context, scenario
    mra.analyze("mr_ff_observer")["plants"]["free"]["spectral_radius"]  # the loop analysis

``simulate``, ``build``, ``analyze``, ``configure``, ``Run`` and ``Built`` live in :mod:`multirate_arm.diagrams.api`; the
systems and design functions in :mod:`multirate_arm.systems`, the scenario wiring and the
command line in :mod:`multirate_arm.diagrams`.
"""

__all__ = ["simulate", "build", "analyze", "configure", "Run", "Built", "UserInputError", "SimulationDiverged",
           "__version__"]

_API = {"simulate", "build", "analyze", "configure", "Run", "Built"}


def __getattr__(name):
    if name in _API:
        from multirate_arm.diagrams import api

        return getattr(api, name)
    if name == "UserInputError":
        from multirate_arm.systems.errors import UserInputError

        return UserInputError
    if name == "SimulationDiverged":   # a run that left its bounds (the command line's exit status 3)
        from multirate_arm.diagrams.wiring.simulation import SimulationDiverged

        return SimulationDiverged
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            return version("multirate-arm")
        except PackageNotFoundError:   # run from a source tree that was never installed
            return "0+unknown"
    raise AttributeError(f"module 'multirate_arm' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
