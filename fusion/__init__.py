"""The localizer: factor graph and gating policies, Kalman filter, HoQ, metrics, experiments, the CLI."""

__version__ = "0.1.0"
