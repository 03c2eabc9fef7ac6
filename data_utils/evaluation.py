"""The evaluation protocol: Euler-angle error and MPJPE of a predictor.

One function, ``evaluate``, scores any *predictor* (normalised observed frames
``[n, 50, d]`` in, normalised predicted frames ``[n, 25, d]`` out) on a dataset's
test windows. The zero-velocity baseline, a Keras model, a checkpoint and a
loaded SavedModel are all predictors, and training's periodic evaluation and
``eval.py`` call this same function, so their numbers cannot differ.

Euler error (Martinez et al. 2017): prediction and ground truth are unnormalised
(dropped dims at their training mean, as the reference code does for both),
every joint triplet from column 3 on goes expmap -> Euler, columns 0..5 are set
to 0, columns whose ground-truth std is <= 1e-4 are ignored (std over the 25
future frames for H3.6M, over the whole 75-frame window for CMU), and each
frame's error is the Euclidean norm over the kept columns.
"""

import numpy as np

from data_utils.kinematics import forward_kinematics
from data_utils.rotations import expmap_to_euler

__all__ = ["HORIZONS_MS", "HORIZON_FRAMES", "FRAME_MS", "euler_error", "evaluate",
           "evaluate_with_validation", "zero_velocity_predictor"]

FRAME_MS = 40
HORIZONS_MS = (80, 160, 320, 400, 560, 720, 840, 1000)
HORIZON_FRAMES = tuple(ms // FRAME_MS - 1 for ms in HORIZONS_MS)  # 1, 3, 7, 9, ...


def to_euler(raw):
    """``[..., D]`` raw expmap frames -> ``[..., D]`` with triplets as Euler, 0..5 zeroed."""
    raw = np.asarray(raw, dtype=np.float64)
    out = raw.copy()
    lead = raw.shape[:-1]
    n = (raw.shape[-1] - 3) // 3
    out[..., 3:3 + 3 * n] = expmap_to_euler(raw[..., 3:3 + 3 * n].reshape(lead + (n, 3))).reshape(
        lead + (3 * n,))
    out[..., 0:6] = 0.0
    return out


def euler_error(pred_raw, true_raw, mask_raw=None):
    """Per-window, per-frame Euler error ``[n, T]``.

    Args:
      pred_raw, true_raw: ``[n, T, D]`` raw expmap frames.
      mask_raw: frames ``[n, T', D]`` whose Euler std decides the kept columns;
        defaults to ``true_raw``.
    """
    pred_e = to_euler(pred_raw)
    true_e = to_euler(true_raw)
    mask_e = true_e if mask_raw is None else to_euler(mask_raw)
    keep = np.std(mask_e, axis=1) > 1e-4  # [n, D]
    sq = (pred_e - true_e) ** 2 * keep[:, None, :]
    return np.sqrt(sq.sum(axis=-1))


def zero_velocity_predictor(observed, horizon=25):
    """Repeat the last observed frame (the zero-velocity baseline)."""
    observed = np.asarray(observed)
    return np.repeat(observed[:, -1:, :], horizon, axis=1)


def _stderr(x):
    n = x.shape[0]
    return (x.std(axis=0, ddof=1) / np.sqrt(n)) if n > 1 else np.zeros(x.shape[1:])


def predict_in_batches(predictor, observed, batch_size):
    outs = [np.asarray(predictor(observed[i:i + batch_size]))
            for i in range(0, observed.shape[0], batch_size)]
    return np.concatenate(outs, axis=0)


def evaluate(predictor, dataset, model_name="model", actions=None, batch_size=256,
             with_mpjpe=True, return_predictions=False, per_window=False):
    """Score ``predictor`` on ``dataset``'s test windows.

    Args:
      predictor: callable, normalised ``[n, 50, d]`` -> normalised ``[n, 25, d]``.
      dataset: a ``data_utils.MotionDataset`` (its statistics and test windows).
      model_name: the name recorded in the result.
      actions: subset of the dataset's scorable actions (default all of them).
      batch_size: windows per predictor call.
      with_mpjpe: also compute the MPJPE (forward kinematics, mm).
      return_predictions: also return ``{action: raw predictions [n, 25, D]}``.
      per_window: also keep each window's errors at the horizons
        (``"window_errors"`` per action, ``[n][8]``; ``data_utils.ood``).

    Returns:
      The result dict of the JSON format in the README: dataset, protocol,
      model, horizons_ms, per-action mean/stderr/mpjpe_mm (lists aligned with
      horizons_ms, plus the full 25-frame curves), the average over the scored
      actions, the skipped actions with reasons, and the missing files; for a
      dataset's ``validation_split()``, also ``"split": "validation"`` and
      ``"holdout"`` (what was held out, e.g. ``"S11"``).
    """
    stats = dataset.stats
    names = list(dataset.test) if actions is None else [a for a in actions if a in dataset.test]
    per_action, preds = {}, {}
    hz = list(HORIZON_FRAMES)
    for action in names:
        tw = dataset.test[action]
        pred_norm = predict_in_batches(predictor, tw.observed, batch_size)
        horizon = tw.future_raw.shape[1]
        if pred_norm.shape != (tw.observed.shape[0], horizon, stats.num_used_dims):
            raise ValueError(
                f"predictor returned shape {pred_norm.shape} for {action}; expected "
                f"{(tw.observed.shape[0], horizon, stats.num_used_dims)}")
        if not np.all(np.isfinite(pred_norm)):
            raise ValueError(f"predictor returned non-finite values for {action}")
        pred_raw = stats.unnormalize(pred_norm)
        err = euler_error(pred_raw, tw.future_raw, tw.mask_raw)
        entry = {
            "mean": err.mean(0)[hz].tolist(),
            "stderr": _stderr(err)[hz].tolist(),
            "mean_all_frames": err.mean(0).tolist(),
            "num_windows": int(err.shape[0]),
        }
        if per_window:
            entry["window_errors"] = err[:, hz].tolist()
        if with_mpjpe:
            pos_err = np.linalg.norm(
                forward_kinematics(pred_raw, dataset.skeleton)
                - forward_kinematics(tw.future_raw, dataset.skeleton), axis=-1).mean(-1)
            entry["mpjpe_mm"] = pos_err.mean(0)[hz].tolist()
            entry["mpjpe_stderr"] = _stderr(pos_err)[hz].tolist()
        per_action[action] = entry
        preds[action] = pred_raw
    average = {}
    if per_action:
        average["mean"] = np.mean([per_action[a]["mean"] for a in per_action], 0).tolist()
        if with_mpjpe:
            average["mpjpe_mm"] = np.mean([per_action[a]["mpjpe_mm"] for a in per_action],
                                          0).tolist()
        average["actions"] = list(per_action)
    result = {
        "dataset": dataset.name,
        "protocol": dataset.protocol,
        "model": model_name,
        "horizons_ms": list(HORIZONS_MS),
        "actions": per_action,
        "average": average,
        "skipped": dict(dataset.skipped),
        "missing_files": list(dataset.missing_files),
    }
    if getattr(dataset, "split", "test") != "test":  # a held-out training split
        result["split"] = dataset.split
        result["holdout"] = dataset.validation_holdout
    if return_predictions:
        return result, preds
    return result


def evaluate_with_validation(predictor, dataset, model_name="model", with_mpjpe=False):
    """A training run's periodic evaluation: ``evaluate`` on the test windows
    and, when ``dataset`` holds a split out (``load_dataset(validation=...)``),
    its result on that split under ``"validation"``."""
    result = evaluate(predictor, dataset, model_name=model_name, with_mpjpe=with_mpjpe)
    if dataset.validation_holdout:
        result["validation"] = evaluate(predictor, dataset.validation_split(),
                                        model_name=model_name, with_mpjpe=with_mpjpe)
    return result
