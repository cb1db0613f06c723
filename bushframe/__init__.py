"""bushframe: nonlinear dynamics of hydraulic bushings.

The Python API has the same verbs as the command line::

    from bushframe import load_model, run, fit, load_measured
    model = load_model("model_defs/IV-1.yaml", {"mu_c": 8.0})
    res = run(model, amplitudes_m=[1e-4, 2e-3], freqs_hz=range(1, 51))
"""
__version__ = "0.1.0"

__all__ = ["__version__", "load_model", "run", "fit", "load_measured", "SweepResult", "SweepInterrupted",
           "RK4GLSettings", "HBSettings", "BushframeError", "InputError"]


def __getattr__(name):  # lazy: `import bushframe` stays cheap for plugins and the CLI
    if name == "load_model":
        from .model import load_model
        return load_model
    if name in ("run", "SweepResult", "SweepInterrupted"):
        from . import sweep
        return getattr(sweep, name)
    if name == "fit":
        from .fit import fit
        return fit
    if name == "load_measured":
        from .data import load_measured
        return load_measured
    if name == "RK4GLSettings":
        from .solvers.rk4gl import RK4GLSettings
        return RK4GLSettings
    if name == "HBSettings":
        from .solvers.hb import HBSettings
        return HBSettings
    if name in ("BushframeError", "InputError"):
        from . import errors
        return getattr(errors, name)
    raise AttributeError(f"module 'bushframe' has no attribute {name!r}")
