"""SavedModel export for TF Serving, with normalisation inside the graph.

  python -m cha_tf.export --model_dir=RUN --export_dir=BASE [--version=N] [--checkpoint=S]
      [--format=savedmodel|litert]

writes ``BASE/N/`` (the next free integer by default, never an existing one)
with two signatures:

- ``serving_default``: ``seed`` float32 ``[batch, 50, 99]`` raw expmap frames
  (117 for CMU) -> ``prediction`` ``[batch, 25, 99]`` raw frames. The used dims'
  normalisation and the restore of the dropped dims (at their training mean)
  happen inside the graph, so a client needs no statistics.
- ``predict_normalized``: ``observed`` ``[batch, 50, d]`` normalised used dims ->
  ``prediction`` ``[batch, 25, d]``, for research use.
- ``stream_step``: ``frame`` ``[batch, 99]`` one raw frame and the stream's state
  (``cha_tf.streaming.state_names``) -> ``prediction`` ``[batch, 25, 99]`` and the
  next state under the same names: one forecast per incoming frame, behind
  ``cha_tf.Forecaster``.

``--format=litert`` writes LiteRT files instead (``cha_tf.litert``).

Metadata (dataset, horizon, frame rate, observed frames, statistics) is stored
as the asset ``assets/metadata.json`` and as variables readable after loading.
The export is written to a temporary folder beside ``BASE/N`` and renamed into
place only when complete, so TF Serving never sees a half-written version.
"""

import json
import os


from cha_tf.choices import EXPORT_FORMATS, LITERT_VARIANTS, PRECISIONS

if __name__ == "__main__":  # hide TensorFlow's start-up lines before anything imports it
    from cha_tf import cli

__all__ = ["ServingModule", "export_model", "export_run", "next_version", "read_metadata"]
# Public here since the first export module; imported when first used, so that a
# bad --model_dir or --checkpoint fails before TensorFlow loads.
_FROM_SERVING = ("ServingModule", "build_metadata", "next_version", "write_version")


def __getattr__(name):
    if name in _FROM_SERVING:
        from cha_tf import serving
        return getattr(serving, name)
    raise AttributeError(f"module 'cha_tf.export' has no attribute {name!r}")

METADATA_ASSET = "metadata.json"


def export_model(model, stats, dataset, export_base, version=None, extra_metadata=None,
                 jit_compile=False):
    """Export ``model`` as a SavedModel to ``export_base/version``; returns its path.

    ``jit_compile`` XLA-compiles the forecast inside the signatures (the
    serving binary must then include XLA's CPU/GPU JIT, as TensorFlow and
    TF Serving's standard builds do).

    Raises:
      FileExistsError: ``version`` already exists (nothing is overwritten).
    """
    import tensorflow as tf

    from cha_tf.serving import ServingModule, build_metadata, write_version
    meta = build_metadata(model, stats, dataset,
                          dict(extra_metadata or {}, jit_compile=bool(jit_compile)))

    def write(out):
        meta_src = os.path.join(os.path.dirname(out), "_metadata_src.json")
        with open(meta_src, "w") as f:
            json.dump(meta, f)
        module = ServingModule(model, stats, dataset, meta_src, jit_compile=jit_compile)
        signatures = {"serving_default": module.serve.get_concrete_function(),
                      "predict_normalized": module.predict_normalized.get_concrete_function()}
        if module.stream_step is not None:
            signatures["stream_step"] = module.stream_step.get_concrete_function()
        # Serving needs no gradients: without them the custom-gradient H levels are
        # not traced again for the file (a third of the export time).
        tf.saved_model.save(module, out, signatures=signatures,
                            options=tf.saved_model.SaveOptions(experimental_custom_gradients=False))

    return write_version(export_base, version, write)


FORMATS = EXPORT_FORMATS


def export_run(model_dir, export_base, version=None, checkpoint=None, precision=None,
               jit_compile=False, export_format="savedmodel", litert_variants=None):
    """Export a ``train.py`` run or pretrained folder (its latest checkpoint by default).

    ``checkpoint`` takes every ``--checkpoint`` value of ``eval.py``
    (``cha_tf.loading.load_checkpoints``): a step, ``best_validation``, or
    several steps whose weights are averaged (the metadata lists them as
    ``averaged_checkpoints``). ``precision`` (``"float32"`` /
    ``"mixed_bfloat16"``) overrides the run's compute precision in the served
    graph; the weights are the same. ``export_format="litert"`` writes
    ``cha_tf.litert.export_litert``'s files (``litert_variants``: which weight
    types, default all three) instead of a SavedModel.
    """
    from cha_tf import loading, run_config
    if export_format not in FORMATS:
        raise ValueError(f"--format must be one of {', '.join(FORMATS)}, got {export_format!r}")
    overrides = {"precision": precision} if precision else None
    # load_checkpoints resolves the spec before it imports TensorFlow: a bad one fails fast.
    model, stats, config, paths = loading.load_checkpoints(model_dir, checkpoint, overrides)
    extra = {"checkpoint": run_config.last_checkpoint(paths), "git_commit": config.get("git_commit")}
    if len(paths) > 1:
        extra["averaged_checkpoints"] = list(paths)
    dataset = config["flags"]["dataset"]
    if export_format == "litert":
        from cha_tf import litert
        return litert.export_litert(model, stats, dataset, export_base, version, extra,
                                    variants=litert_variants)
    return export_model(model, stats, dataset, export_base, version, extra,
                        jit_compile=jit_compile)


def read_metadata(export_path):
    """The export's metadata dict (without loading TensorFlow graphs)."""
    path = os.path.join(export_path, "assets", METADATA_ASSET)
    if not os.path.isfile(path):
        alt = [p for p in (os.listdir(os.path.join(export_path, "assets"))
                           if os.path.isdir(os.path.join(export_path, "assets")) else [])
               if p.endswith(".json")]
        if not alt:
            raise FileNotFoundError(f"{export_path} has no assets/{METADATA_ASSET}: not a cha_tf export")
        path = os.path.join(export_path, "assets", alt[0])
    with open(path) as f:
        return json.load(f)


def main(argv):
    from absl import app
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {' '.join(argv[1:])}")
    if not FLAGS.model_dir or not FLAGS.export_dir:
        raise app.UsageError("--model_dir and --export_dir are required")
    try:
        path = export_run(FLAGS.model_dir, FLAGS.export_dir, FLAGS.version, FLAGS.checkpoint,
                          FLAGS.precision, FLAGS.jit_compile, FLAGS["format"].value,
                          FLAGS.litert_variants)
    except (FileNotFoundError, FileExistsError, ValueError, ImportError) as e:
        raise app.UsageError(f"--model_dir={FLAGS.model_dir}: {e}") from None
    print(f"exported {path}")
    return 0


if __name__ == "__main__":
    from absl import flags
    flags.DEFINE_string("model_dir", None, "A train.py run directory.")
    flags.DEFINE_string("export_dir", None, "Export base folder (TF Serving's model base path).")
    flags.DEFINE_integer("version", None, "Version number (default: next free integer).")
    from cha_tf.checkpoint_spec import define_checkpoint_flag
    define_checkpoint_flag("Checkpoint step (default: latest), best_validation (a run trained "
                           "with --validation), or a comma list of steps and A-B ranges whose "
                           "weights are averaged, as eval.py --checkpoint.")
    flags.DEFINE_enum("precision", None, list(PRECISIONS),
                      "Compute precision of the served graph (default: the run's).")
    flags.DEFINE_bool("jit_compile", False, "XLA-compile the forecast in the served graph.")
    flags.DEFINE_enum("format", "savedmodel", list(FORMATS), "savedmodel (TF Serving) or "
                      "litert (.tflite files for CPUs and edge devices, cha_tf.litert).")
    flags.DEFINE_list("litert_variants", list(LITERT_VARIANTS), "With --format=litert: the weight "
                      "types written: fp32, float16, int8 (dynamic-range).")
    FLAGS = flags.FLAGS
    cli.run(main)
