"""The serving graph of a CHA model and the versioned export folder it is written to.

``ServingModule`` wraps a model with its statistics: raw expmap frames in and out
(``serving_default``), normalised dims (``predict_normalized``) and the streaming
step (``stream_step``). ``cha_tf.export`` saves it as a SavedModel and
``cha_tf.litert`` converts its functions to LiteRT files; both write a version
folder through ``write_version``.
"""

import os
import shutil
import tempfile

import numpy as np
import tensorflow as tf

from cha_tf import streaming

__all__ = ["FRAME_RATE_HZ", "ServingModule", "build_metadata", "next_version", "write_version"]

FRAME_RATE_HZ = 25.0


class ServingModule(tf.Module):
    """Wraps a CHA model with its statistics behind explicit serving signatures."""

    def __init__(self, model, stats, dataset, metadata_path=None, jit_compile=False):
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
        # Raw dim j is column restore_index[j] of [used dims..., 0]: a gather,
        # exact in every runtime (a 0/1 matrix product would be quantised in an
        # int8 LiteRT file, its inputs rounded to int8 with it).
        restore_index = np.full(mean.shape[0], used.shape[0], np.int32)
        restore_index[used] = np.arange(used.shape[0])
        self._restore_index = tf.constant(restore_index)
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
        padded = tf.concat([raw_used, tf.zeros_like(raw_used[..., :1])], axis=-1)
        return tf.gather(padded, self._restore_index, axis=-1) + self._dropped_mean

    def forecast_raw(self, seed):
        """``serving_default`` without its input checks (the LiteRT graph: its
        interpreter checks shapes; ``cha_tf.litert`` checks values)."""
        return self.restore(self._forward(self.normalize(seed)))

    def stream_outputs(self, frame, *state):
        """``stream_step`` without its input checks: the raw frame and the state in
        ``streaming.state_names`` order -> ``{"prediction": raw forecast, **next state}`` (the
        SavedModel signature, the LiteRT graph and the Keras backend alike)."""
        prediction, state = streaming.stream_step(
            self.model, self.normalize(frame),
            dict(zip(streaming.state_names(self.model), state)))
        return dict(state, prediction=self.restore(prediction))

    def stream_specs(self, batch=None):
        """Input specs of ``stream_step``: the raw frame, then the state."""
        shapes = streaming.state_shapes(self.model)
        return ([tf.TensorSpec([batch, self.num_raw_dims], tf.float32, name="frame")]
                + [tf.TensorSpec([batch] + list(shapes[n]), tf.float32, name=n)
                   for n in streaming.state_names(self.model)])

    def _serve(self, seed):
        return {"prediction": self.forecast_raw(self._check(seed, "seed", self.num_raw_dims))}

    def _stream_step(self, frame, *state):
        return self.stream_outputs(self._check_frame(frame), *state)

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
