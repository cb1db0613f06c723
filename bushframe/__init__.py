"""bushframe: nonlinear dynamics of hydraulic bushings."""
__version__ = "0.1.0"
