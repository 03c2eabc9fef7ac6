"""Everything about data: files -> normalised windows and back. No Keras here."""

from data_utils.datasets import (DATASETS, MotionDataset, TestWindows, dataset_family,
                                 load_dataset, parse_actions, parse_validation)
from data_utils.evaluation import (HORIZONS_MS, evaluate, evaluate_with_validation,
                                   euler_error, zero_velocity_predictor)
from data_utils.io import DataError
from data_utils.normalization import NormStats, compute_stats

__all__ = ["DATASETS", "MotionDataset", "TestWindows", "load_dataset", "parse_actions", "parse_validation",
           "dataset_family",
           "HORIZONS_MS", "evaluate", "evaluate_with_validation", "euler_error", "zero_velocity_predictor", "DataError",
           "NormStats", "compute_stats"]
