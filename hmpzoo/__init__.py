"""hmpzoo: hybrid motion priors for humanoid locomotion, reproducible and comparable."""

__version__ = "0.1.0"
