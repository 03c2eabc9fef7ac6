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
  (``cha_tf.streaming.STATE_NAMES``) -> ``prediction`` ``[batch, 25, 99]`` and the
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
import shutil
import tempfile

import numpy as np

if __name__ == "__main__":  # quiet TensorFlow's C++ start-up lines (cha_tf.cli)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
import tensorflow as tf  # noqa: E402

from cha_tf import streaming  # noqa: E402

__all__ = ["ServingModule", "export_model", "export_run", "next_version", "read_metadata"]

METADATA_ASSET = "metadata.json"
FRAME_RATE_HZ = 25.0


class ServingModule(tf.Module):
    """Wraps a CHA model with its statistics behind explicit serving signatures."""

    def __init__(self, model, stats, dataset, metadata_path, jit_compile=False):
        super().__init__(name="cha_serving")
        self.model = model
        # The forecast itself may be XLA-compiled (fewer, fused kernels: about
        # half the batch-1 latency on CPU); the shape checks around it cannot.
        forward = lambda x: self.model(x, training=False)  # noqa: E731
        self._forward = tf.function(forward, jit_compile=True) if jit_compile else forward
        mean = np.asarray(stats["mean"], np.float32)
        std = np.asarray(stats["std"], np.float32)
        used = np.asarray(stats["used_dims"], np.int32)
        self.num_raw_dims = int(mean.shape[0])
        self.num_used_dims = int(used.shape[0])
        self.observed_frames_value = int(model.observed_frames)
        self._used = tf.constant(used)
        self._mean_used = tf.constant(mean[used])
        self._std_used = tf.constant(std[used])
        select = np.zeros((used.shape[0], mean.shape[0]), np.float32)
        select[np.arange(used.shape[0]), used] = 1.0
        self._select = tf.constant(select)
        dropped_mean = mean.copy()
        dropped_mean[used] = 0.0
        self._dropped_mean = tf.constant(dropped_mean)
        # Metadata readable after tf.saved_model.load.
        self.dataset = tf.Variable(dataset, trainable=False, name="dataset")
        self.horizon = tf.Variable(int(model.horizon), trainable=False, name="horizon")
        self.frame_rate_hz = tf.Variable(FRAME_RATE_HZ, trainable=False, name="frame_rate_hz")
        self.observed_frames = tf.Variable(self.observed_frames_value, trainable=False,
                                           name="observed_frames")
        if metadata_path:  # the SavedModel's asset (LiteRT files keep metadata beside them)
            self.metadata_file = tf.saved_model.Asset(metadata_path)

        raw_spec = tf.TensorSpec([None, self.observed_frames_value, self.num_raw_dims],
                                 tf.float32, name="seed")
        norm_spec = tf.TensorSpec([None, self.observed_frames_value, self.num_used_dims],
                                  tf.float32, name="observed")
        self.serve = tf.function(self._serve, input_signature=[raw_spec])
        self.predict_normalized = tf.function(self._predict_normalized,
                                              input_signature=[norm_spec])
        self.stream_step = (tf.function(self._stream_step, input_signature=self.stream_specs())
                            if model.encoder_type == "chm" else None)

    def _check(self, tensor, name, dims):
        """Runtime checks (a concrete signature does not verify shapes itself): rank,
        frames and dims, each error saying ``NAME must be [batch, 50, D]``, then
        finite values, the error naming the first sample with NaN or inf."""
        expected = f"{name} must be [batch, {self.observed_frames_value}, {dims}]"
        # Checked through the runtime shape, padded so that no index is out of
        # bounds: the signature's static rank 3 lets TensorFlow fold tf.rank()
        # away, whatever rank a client (TF Serving passes any) sends.
        shape = tf.shape(tensor)
        padded = tf.concat([shape, [-1, -1, -1]], axis=0)
        size_checks = [
            tf.debugging.Assert(
                tf.logical_and(tf.equal(tf.size(shape), 3),
                               tf.equal(padded[1], self.observed_frames_value)),
                [f"{expected}: wrong rank or wrong number of frames; got shape", shape]),
            tf.debugging.Assert(tf.equal(padded[2], dims),
                                [f"{expected}: wrong number of dims; got shape", shape])]
        with tf.control_dependencies(size_checks):
            bad = tf.reduce_any(tf.logical_not(tf.math.is_finite(tensor)), axis=[1, 2])
            finite_check = tf.debugging.Assert(
                tf.logical_not(tf.reduce_any(bad)),
                [f"{name} must be finite: NaN or inf in sample",
                 tf.argmax(tf.cast(bad, tf.int32), output_type=tf.int32),
                 "(0-based) of the batch"])
        with tf.control_dependencies([finite_check]):
            return tf.identity(tensor)

    def normalize(self, raw):
        """Raw frames ``[..., D]`` -> normalised used dims ``[..., d]``."""
        return (tf.gather(raw, self._used, axis=-1) - self._mean_used) / self._std_used

    def restore(self, y):
        """Normalised used dims ``[batch, frames, d]`` -> raw frames, the dropped dims
        at their training mean."""
        raw_used = y * self._std_used + self._mean_used
        return tf.einsum("btu,ud->btd", raw_used, self._select) + self._dropped_mean

    def forecast_raw(self, seed):
        """``serving_default`` without its input checks (the LiteRT graph: its
        interpreter checks shapes; ``cha_tf.litert`` checks values)."""
        return self.restore(self._forward(self.normalize(seed)))

    def stream_raw(self, frame, state):
        """``stream_step`` without its input checks: ``(raw prediction, next state)``."""
        prediction, state = streaming.stream_step(self.model, self.normalize(frame), state)
        return self.restore(prediction), state

    def stream_specs(self, batch=None):
        """Input specs of ``stream_step``: the raw frame, then the state."""
        shapes = streaming.state_shapes(self.model)
        return ([tf.TensorSpec([batch, self.num_raw_dims], tf.float32, name="frame")]
                + [tf.TensorSpec([batch] + list(shapes[n]), tf.float32, name=n)
                   for n in streaming.STATE_NAMES])

    def _serve(self, seed):
        return {"prediction": self.forecast_raw(self._check(seed, "seed", self.num_raw_dims))}

    def _stream_step(self, frame, *state):
        frame = self._check_frame(frame)
        prediction, state = self.stream_raw(frame, dict(zip(streaming.STATE_NAMES, state)))
        return dict(state, prediction=prediction)

    def _check_frame(self, frame):
        shape = tf.shape(frame)
        check = tf.debugging.Assert(
            tf.reduce_all(tf.math.is_finite(frame)),
            ["frame must be finite: NaN or inf in the frame of shape", shape])
        with tf.control_dependencies([check]):
            return tf.identity(frame)

    def _predict_normalized(self, observed):
        observed = self._check(observed, "observed", self.num_used_dims)
        return {"prediction": self._forward(observed)}


def next_version(export_base):
    """1 + the largest integer version folder in ``export_base`` (1 when none)."""
    if not os.path.isdir(export_base):
        return 1
    versions = [int(n) for n in os.listdir(export_base) if n.isdigit()]
    return max(versions, default=0) + 1


def build_metadata(model, stats, dataset, extra_metadata=None):
    """What an export records of its model: dataset, shapes, statistics, config."""
    meta = {"dataset": dataset, "horizon": int(model.horizon),
            "observed_frames": int(model.observed_frames), "frame_rate_hz": FRAME_RATE_HZ,
            "num_raw_dims": len(stats["mean"]), "num_used_dims": len(stats["used_dims"]),
            "stats": stats, "model_config": model.get_config()}
    if model.encoder_type == "chm":
        meta["stream_state"] = {k: list(v) for k, v in streaming.state_shapes(model).items()}
    meta.update(extra_metadata or {})
    return meta


def write_version(export_base, version, write):
    """Create ``export_base/version`` atomically: ``write(tmp_folder)`` fills a
    temporary folder beside it, renamed into place only when ``write`` returns.
    ``version`` ``None`` takes the next free one. Returns the final path.

    Raises:
      FileExistsError: ``version`` already exists (nothing is overwritten).
    """
    os.makedirs(export_base, exist_ok=True)
    version = next_version(export_base) if version is None else int(version)
    if version < 1:
        raise ValueError(f"--version must be a positive integer, got {version}")
    final = os.path.join(export_base, str(version))
    if os.path.exists(final):
        raise FileExistsError(f"{final} already exists; exports are never overwritten "
                              "(omit --version to take the next free one)")
    tmp = tempfile.mkdtemp(prefix=f".{version}.tmp-", dir=export_base)
    try:
        out = os.path.join(tmp, "model")
        os.makedirs(out)
        write(out)
        os.rename(out, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def export_model(model, stats, dataset, export_base, version=None, extra_metadata=None,
                 jit_compile=False):
    """Export ``model`` as a SavedModel to ``export_base/version``; returns its path.

    ``jit_compile`` XLA-compiles the forecast inside the signatures (the
    serving binary must then include XLA's CPU/GPU JIT, as TensorFlow and
    TF Serving's standard builds do).

    Raises:
      FileExistsError: ``version`` already exists (nothing is overwritten).
    """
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
        tf.saved_model.save(module, out, signatures=signatures)

    return write_version(export_base, version, write)


FORMATS = ("savedmodel", "litert")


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
    from cha_tf import cli
    from cha_tf.checkpoint_spec import define_checkpoint_flag
    define_checkpoint_flag("Checkpoint step (default: latest), best_validation (a run trained "
                           "with --validation), or a comma list of steps and A-B ranges whose "
                           "weights are averaged, as eval.py --checkpoint.")
    from cha_tf.model import PRECISIONS
    flags.DEFINE_enum("precision", None, list(PRECISIONS),
                      "Compute precision of the served graph (default: the run's).")
    flags.DEFINE_bool("jit_compile", False, "XLA-compile the forecast in the served graph.")
    flags.DEFINE_enum("format", "savedmodel", list(FORMATS), "savedmodel (TF Serving) or "
                      "litert (.tflite files for CPUs and edge devices, cha_tf.litert).")
    from cha_tf.litert import VARIANTS
    flags.DEFINE_list("litert_variants", list(VARIANTS), "With --format=litert: the weight "
                      "types written: fp32, float16, int8 (dynamic-range).")
    FLAGS = flags.FLAGS
    cli.run(main)
