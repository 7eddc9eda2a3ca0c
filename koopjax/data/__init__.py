"""Logged datasets (one CSV per trial + ``dataset.json``) and data-preparation filters."""

from koopjax.data.dataset import (Dataset, DatasetSummary, Trial, TrialWriter, default_units, read_dataset,
                                  validate_dataset, write_dataset)
from koopjax.data.filters import filter_dataset, filter_trial, moving_average

__all__ = ["Dataset", "DatasetSummary", "Trial", "TrialWriter", "default_units", "filter_dataset",
           "filter_trial", "moving_average", "read_dataset", "validate_dataset", "write_dataset"]
