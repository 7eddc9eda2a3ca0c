"""Shared defaults of the evaluation configs (every key ``koopjax evaluate`` knows)."""

from koopjax.evaluation.runner import base_config  # noqa: F401  (re-exported for the configs)


def get_config():
    return base_config()
