"""ppme: check, optimize and run particle-method simulations."""

__version__ = "0.1.0"
