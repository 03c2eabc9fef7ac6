"""``Forecaster``: one forecast per incoming frame of a live feed.

  forecaster = cha_tf.Forecaster.load("exports/h36m_litert/1", variant="int8")
  for frame in feed:                      # raw expmap frames, 99 (H3.6M) or 117 (CMU) values
      forecast = forecaster.push(frame)   # None until 50 frames (2 s at 25 Hz) were seen
      if forecast is not None:
          show(forecast)                  # [25, D]: the next second at 25 Hz

The same interface runs a Keras model (a run or pretrained folder), an exported
SavedModel (its ``stream_step`` signature) or a LiteRT export (its
``stream_*.tflite``). Each push runs ``cha_tf.streaming.stream_step``, which
keeps what the slid window did not change (the long encoder's convolution
outputs; the short encoder's outputs or, in LiteRT files, its tap products and
the head terms of the windows that read only observed frames,
``cha_tf.tap_slide``) and forecasts what a fresh batch-1 call on the last 50
frames would, up to float rounding.
"""

import os

import numpy as np

from cha_tf import streaming

__all__ = ["Forecaster", "KerasBackend", "SavedModelBackend", "LiteRTBackend", "DEADLINE_MS"]

# A live feed at the model's 25 Hz gives each forecast one frame's time.
DEADLINE_MS = 1000.0 / 25


class KerasBackend:
    """``stream_step`` of a Keras CHA model and its training statistics."""

    def __init__(self, model, stats, dataset, jit_compile=False):
        import tensorflow as tf

        from cha_tf.serving import ServingModule, build_metadata
        self.module = ServingModule(model, stats, dataset)
        _describe(self, build_metadata(model, stats, dataset))
        self._step = tf.function(self.module.stream_outputs,
                                 input_signature=self.module.stream_specs(batch=1),
                                 jit_compile=jit_compile)

    def step(self, frame, state):
        out = self._step(frame, *(state[n] for n in self.state_shapes))
        prediction = out.pop("prediction")
        return prediction.numpy(), out


class SavedModelBackend:
    """The ``stream_step`` signature of a ``cha_tf.export`` SavedModel."""

    def __init__(self, export_path):
        import tensorflow as tf

        from cha_tf.export import read_metadata
        meta = read_metadata(export_path)
        loaded = tf.saved_model.load(export_path)
        if "stream_step" not in loaded.signatures:
            raise ValueError(f"{export_path}: no 'stream_step' signature (exported before "
                             "streaming existed); export it again with python -m cha_tf.export")
        self._loaded, self._fn = loaded, loaded.signatures["stream_step"]
        _describe(self, meta)

    def step(self, frame, state):
        out = self._fn(frame=frame, **state)
        prediction = out.pop("prediction")
        return prediction.numpy(), out


class LiteRTBackend:
    """A ``stream_*.tflite`` file of ``cha_tf.litert.export_litert``."""

    def __init__(self, path, num_threads=None):
        from cha_tf.litert import LiteRTModel
        self.model = LiteRTModel(path, num_threads)
        if self.model.kind != "stream":
            raise ValueError(f"{path} is a {self.model.kind} file; the Forecaster runs the "
                             "export's stream_*.tflite")
        _describe(self, self.model.metadata)

    def step(self, frame, state):
        return self.model.stream_step(frame, state)


def _describe(backend, meta):
    """A backend's shapes, from its export metadata (``cha_tf.serving.build_metadata``)."""
    if "stream_state" not in meta:
        raise ValueError("no stream state in the metadata: streaming needs the CHM encoders "
                         "(encoder_type 'chm'), and an export made since streaming exists")
    backend.num_raw_dims = int(meta["num_raw_dims"])
    backend.observed_frames = int(meta["observed_frames"])
    backend.horizon = int(meta["horizon"])
    backend.dataset = meta["dataset"]
    # The state's names in the order of the stream signature's inputs.
    backend.state_shapes = {n: tuple(shape) for n, shape in meta["stream_state"].items()}


class Forecaster:
    """Streaming forecasts: ``push`` one raw frame, get the next ``horizon`` frames.

    Args:
      backend: a ``KerasBackend``, ``SavedModelBackend`` or ``LiteRTBackend``
        (``Forecaster.load`` picks one from a path).
      input_fps: 25, or 50 for a feed at the datasets' recording rate: every
        other frame is kept (the first, third, ...), as the 25 Hz protocol
        subsamples the recordings, and ``push`` returns ``None`` on the others.

    ``push`` returns ``None`` until ``observed_frames`` (50) frames at 25 Hz have
    been seen, then a ``[horizon, D]`` float32 forecast per kept frame.
    """

    def __init__(self, backend, input_fps=25):
        if input_fps not in (25, 50):
            raise ValueError(f"input_fps must be 25 or 50 (the model's 25 Hz, or 50 Hz "
                             f"subsampled by 2), got {input_fps}")
        self.backend = backend
        self.input_fps = int(input_fps)
        self.reset()

    @classmethod
    def load(cls, path, variant="int8", input_fps=25, checkpoint=None, num_threads=None):
        """A Forecaster over ``path``: a ``.tflite`` file, a LiteRT export folder
        (its ``stream_{variant}.tflite``), a SavedModel version folder, or a
        ``train.py`` run / pretrained folder (Keras; ``checkpoint`` as eval.py's)."""
        if os.path.isfile(path) and path.endswith(".tflite"):
            return cls(LiteRTBackend(path, num_threads), input_fps)
        if not os.path.isdir(path):
            raise FileNotFoundError(f"{path}: no such file or folder")
        if os.path.isfile(os.path.join(path, "metadata.json")):
            stream_file = os.path.join(path, f"stream_{variant}.tflite")
            if not os.path.isfile(stream_file):
                raise FileNotFoundError(f"{path}: LiteRT export without stream_{variant}.tflite"
                                        f" (has {', '.join(sorted(os.listdir(path)))})")
            return cls(LiteRTBackend(stream_file, num_threads), input_fps)
        if os.path.isfile(os.path.join(path, "saved_model.pb")):
            return cls(SavedModelBackend(path), input_fps)
        from cha_tf import loading
        model, stats, config, _ = loading.load_checkpoints(path, checkpoint)
        return cls(KerasBackend(model, stats, config["flags"]["dataset"]), input_fps)

    def reset(self):
        """Forget the feed: the next push starts a new one."""
        self.frames_seen = 0  # pushed frames
        self.frames_kept = 0  # frames at 25 Hz that entered the state
        self.state = streaming.initial_state(self.backend.state_shapes)

    @property
    def ready(self):
        """Whether the state now holds ``observed_frames`` real frames."""
        return self.frames_kept >= self.backend.observed_frames

    def push(self, frame):
        """One raw frame ``[D]`` -> the next ``horizon`` raw frames ``[horizon, D]``, or
        ``None`` (fewer than ``observed_frames`` frames yet, or a 50 Hz frame dropped)."""
        frame = np.asarray(frame, np.float32)
        d = self.backend.num_raw_dims
        if frame.shape not in ((d,), (1, d)):
            raise ValueError(f"frame {self.frames_seen} (0-based) must hold {d} values "
                             f"({self.backend.dataset} raw expmap), got shape {frame.shape}")
        if not np.isfinite(frame).all():
            raise ValueError(f"frame {self.frames_seen} (0-based) must be finite: NaN or inf "
                             "in it; the feed's state is unchanged")
        index = self.frames_seen
        self.frames_seen += 1
        if self.input_fps == 50 and index % 2:
            return None
        prediction, self.state = self.backend.step(frame.reshape(1, d), self.state)
        self.frames_kept += 1
        return prediction[0] if self.ready else None
