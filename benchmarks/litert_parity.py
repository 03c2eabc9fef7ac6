"""LiteRT against the SavedModel on the test windows: outputs and Euler errors.

  python benchmarks/litert_parity.py --saved_model=EXPORT/1 --litert_dir=LITE/1 \\
      --data_dir=h3.6m.zip --output_json=parity.json [--protocol=srnn8]

Both exports must come from the same checkpoint (their metadata's ``checkpoint``
is compared). Every test window is forecast by the SavedModel's
``serving_default`` and by each ``forecast_{variant}.tflite`` present; printed
and written: each variant's largest difference from the SavedModel over all
raw outputs, and its average Euler error over the scorable actions at every
horizon beside the SavedModel's, with the change.
"""

import json
import os
import sys

from absl import app, flags

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from cha_tf import cli  # noqa: E402,F401  (hides TensorFlow's start-up lines)

_SAVED_MODEL = flags.DEFINE_string("saved_model", None, "SavedModel EXPORT_DIR/VERSION.")
_LITERT_DIR = flags.DEFINE_string("litert_dir", None, "LiteRT export EXPORT_DIR/VERSION.")
_DATA_DIR = flags.DEFINE_string("data_dir", None, "The dataset archive or folder.")
_PROTOCOL = flags.DEFINE_string("protocol", "srnn8", "Test windows (as eval.py --protocol).")
_OUTPUT_JSON = flags.DEFINE_string("output_json", None, "Write the figures here.")


def compare(saved_model, litert_dir, dataset):
    """``{"saved_model": avg, variant: {"max_abs_diff", "average", "change"}}``."""
    import numpy as np

    import data_utils
    from cha_tf.predictors import litert_predictor, saved_model_predictor
    reference, ref_preds = data_utils.evaluate(saved_model_predictor(saved_model), dataset,
                                               model_name="SavedModel", with_mpjpe=False,
                                               return_predictions=True)
    out = {"horizons_ms": reference["horizons_ms"], "actions": sorted(reference["actions"]),
           "saved_model": reference["average"]["mean"]}
    for variant in ("fp32", "float16", "int8"):
        path = os.path.join(litert_dir, f"forecast_{variant}.tflite")
        if not os.path.isfile(path):
            continue
        result, preds = data_utils.evaluate(litert_predictor(path), dataset, model_name=variant,
                                            with_mpjpe=False, return_predictions=True)
        diff = max(float(np.abs(preds[a] - ref_preds[a]).max()) for a in ref_preds)
        mean = result["average"]["mean"]
        out[variant] = {"max_abs_diff": diff, "average": mean,
                        "change": [m - r for m, r in zip(mean, out["saved_model"])]}
    return out


def main(argv):
    import data_utils
    from cha_tf.export import read_metadata
    from cha_tf.litert import METADATA_FILE
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if not (_SAVED_MODEL.value and _LITERT_DIR.value):
        raise app.UsageError("--saved_model and --litert_dir are required")
    saved = read_metadata(_SAVED_MODEL.value)
    if saved["dataset"] != "synthetic" and not _DATA_DIR.value:
        raise app.UsageError(f"--data_dir is required for {saved['dataset']}")
    with open(os.path.join(_LITERT_DIR.value, METADATA_FILE)) as f:
        lite = json.load(f)
    if saved.get("checkpoint") != lite.get("checkpoint") or saved["stats"] != lite["stats"]:
        raise app.UsageError(f"the exports come from different checkpoints: "
                             f"{saved.get('checkpoint')} and {lite.get('checkpoint')}")
    dataset = data_utils.load_dataset(saved["dataset"], _DATA_DIR.value, protocol=_PROTOCOL.value,
                                      stats=data_utils.NormStats.from_dict(saved["stats"]),
                                      load_train=False)
    out = compare(_SAVED_MODEL.value, _LITERT_DIR.value, dataset)
    out.update(saved_model=out["saved_model"], protocol=_PROTOCOL.value,
               checkpoint=saved.get("checkpoint"), dataset=saved["dataset"])
    print(f"{len(out['actions'])} actions, {_PROTOCOL.value} windows each; horizons (ms) "
          + " ".join(f"{h:>6}" for h in out["horizons_ms"]))
    print(f"{'SavedModel':<22}" + " ".join(f"{v:6.3f}" for v in out["saved_model"]))
    for variant in ("fp32", "float16", "int8"):
        if variant in out:
            r = out[variant]
            print(f"{'LiteRT ' + variant:<22}" + " ".join(f"{v:6.3f}" for v in r["average"])
                  + f"   max |output diff| {r['max_abs_diff']:.2e}")
            print(f"{'  change':<22}" + " ".join(f"{v:+6.3f}" for v in r["change"]))
    if _OUTPUT_JSON.value:
        from data_utils.files import atomic_write
        atomic_write(_OUTPUT_JSON.value, json.dumps(out, indent=1))  # never a half-written file
        print(f"wrote {_OUTPUT_JSON.value}")
    return 0


if __name__ == "__main__":
    app.run(main)
