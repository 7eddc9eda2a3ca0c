"""Evaluation: experiment drivers and the tables and figures they write."""
