"""Estimators: pure functions from snapshot windows to models."""

from koopjax.estimators.adaptive import GaussianPrior, adaptive_estimator, fit_prior  # noqa: F401
