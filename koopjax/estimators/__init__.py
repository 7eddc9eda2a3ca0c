"""Estimators: pure functions from snapshot windows to models."""
