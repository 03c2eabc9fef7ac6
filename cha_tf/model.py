"""CHA: the convolutional hierarchical autoencoder with recursive rollout."""

import keras
from keras import ops

from cha_tf import tap_slide
from cha_tf.cem_encoder import ConvEncoder2D
from cha_tf.choices import PRECISIONS, ROLLOUTS  # PRECISIONS re-exported as cha_tf.model.PRECISIONS
from cha_tf.encoder import HierarchicalEncoder
from cha_tf.losses import d_loss, l2_penalty
from cha_tf.skeleton import build_hierarchy, get_skeleton

__all__ = ["CHA", "PRECISIONS"]


@keras.saving.register_keras_serializable(package="cha_tf")
class CHA(keras.Model):
    """The convolutional hierarchical autoencoder (paper section 3.3, Eq. 1 to 5).

    A long-term encoder reads all observed frames (``V_l = E_l(X)``, Eq. 1), a
    short-term encoder the last ``short_window`` frames (``V_s^t = E_s(X_C^t)``,
    Eq. 2); the concatenated features (Eq. 3) go through a decoder of two fully
    connected layers whose output is added to the current frame (the residual
    link of Eq. 5). The short window then slides over the predicted frame and
    the step repeats ``horizon`` times.

    Inputs are normalised frames restricted to the used dims: ``[batch,
    observed_frames, len(used_dims)]``; outputs ``[batch, horizon, len(used_dims)]``.

    Args:
      skeleton: ``"h36m"`` or ``"cmu"`` (``"synthetic"`` uses the H3.6M tree).
      used_dims: the raw dims the model sees (from the training statistics);
        defaults to the skeleton's standard 54 / 70.
      observed_frames: seed length n (50).
      short_window: C, frames of the short-term encoder (20).
      horizon: predicted frames m (25).
      filters: (H1, H2, H3) filters per node (64, 256, 320).
      feature_units: size of each encoder's feature (256).
      decoder_units: hidden size of the decoder (256).
      kernel_size: temporal kernel (5).
      dropout: drop rate after each H level (0.2; the paper's 0.8 is keep prob).
      fc_dropout: drop rate after the last H level, before each encoder's FC
        (None: ``dropout``); CNNHD's CMU model drops 0.5 there.
      decoder_dropout: drop rate after the decoder's hidden layer (0: none, the
        paper's); CNNHD's CMU model drops 0.5 there.
      negative_slope: LeakyReLU slope (0.2).
      eta: D-loss decay (0.9), Eq. 11.
      l2: weight of the L2 term, Eq. 10 (the paper gives no value).
      distance: D-loss frame distance, ``"l2"`` or ``"l1"``.
      encoder_type: ``"chm"`` (this paper) or ``"cem"`` (the 2D-convolution
        encoder of Li et al. 2018, for comparisons only).
      rollout: ``"unrolled"`` (25 copies of the step in the graph: fastest
        steps) or ``"loop"`` (a symbolic loop: a small graph that traces about
        3x faster, steps about 30% slower on small models); same function.
      reuse_convolutions: at inference (and in training without dropout),
        step k + 1 of the rollout recomputes only the short encoder's outputs
        whose receptive field changed when the window slid one frame
        (``HierarchicalEncoder.slide_window``); same function up to rounding.
      precision: ``"float32"`` or ``"mixed_bfloat16"`` (encoders and decoder
        compute in bfloat16 with float32 variables; the seed, the rollout
        buffer and the residual sums of Eq. 5 stay float32).
      implementations, inference_implementations: per H level (H1, H2, H3),
        the ``HierarchicalConv1D`` implementation both CHM encoders use in
        training and at inference (``"per_node"``, ``"fused"``, ``"im2col"``:
        the same function, different speed); ``None`` keeps
        ``HierarchicalEncoder``'s defaults, the fastest measured on CPU
        (``benchmarks/layers.py`` times them per level on your machine).

    Example:
      >>> model = CHA(skeleton="h36m")
      >>> model(np.zeros((2, 50, 54), "float32")).shape
      (2, 25, 54)
    """

    # How the sliding rollout (``reuse_convolutions``) reuses a step's work at
    # inference: "outputs", the level outputs whose receptive field did not
    # change (the SavedModel's), or "tap_products", each level input row's
    # products with the kernel taps (``cha_tf.tap_slide``: fewer multiply-adds,
    # the LiteRT export's). Same function; not part of the config.
    slide_by = "outputs"

    def __init__(self, skeleton="h36m", used_dims=None, observed_frames=50, short_window=20,
                 horizon=25, filters=(64, 256, 320), feature_units=256, decoder_units=256,
                 kernel_size=5, dropout=0.2, negative_slope=0.2, eta=0.9, l2=1e-5,
                 distance="l2", encoder_type="chm", rollout="unrolled", reuse_convolutions=True,
                 precision="float32", implementations=None, inference_implementations=None,
                 fc_dropout=None, decoder_dropout=0.0, **kwargs):
        # The model's own computations (buffer, residual sums) are float32 even
        # under a global mixed policy; `precision` sets its sub-layers' policy.
        kwargs.pop("dtype", None)
        super().__init__(dtype="float32", **kwargs)
        if precision not in PRECISIONS:
            raise ValueError(
                f"precision must be 'float32' or 'mixed_bfloat16', got {precision!r}")
        if rollout not in ROLLOUTS:
            raise ValueError(f"rollout must be 'loop' or 'unrolled', got {rollout!r}")
        if encoder_type not in ("chm", "cem"):
            raise ValueError(f"encoder_type must be 'chm' or 'cem', got {encoder_type!r}")
        self.precision, self.rollout, self.encoder_type = precision, rollout, encoder_type
        self.reuse_convolutions = bool(reuse_convolutions)
        sk = get_skeleton(skeleton)
        self.skeleton = skeleton
        self.used_dims = [int(d) for d in (sk.used_dims if used_dims is None else used_dims)]
        self.num_dims = len(self.used_dims)
        self._set_lengths(observed_frames, short_window, horizon)
        self.filters = tuple(int(f) for f in filters)
        self.feature_units = int(feature_units)
        self.decoder_units = int(decoder_units)
        self.kernel_size = int(kernel_size)
        self._set_dropouts(dropout, fc_dropout, decoder_dropout)
        self.negative_slope = float(negative_slope)
        self.eta = float(eta)
        self.l2 = float(l2)
        self.distance = distance
        self.implementations = None if implementations is None else list(implementations)
        self.inference_implementations = (None if inference_implementations is None
                                          else list(inference_implementations))
        self._make_layers(sk)

    def _set_lengths(self, observed_frames, short_window, horizon):
        self.observed_frames = int(observed_frames)
        self.short_window = int(short_window)
        self.horizon = int(horizon)
        if not 0 < self.short_window <= self.observed_frames:
            raise ValueError(
                f"short_window must be in 1..observed_frames ({self.observed_frames}), "
                f"got {short_window}")
        if self.horizon < 1:
            raise ValueError(f"horizon must be positive, got {horizon}")

    def _set_dropouts(self, dropout, fc_dropout, decoder_dropout):
        """Drop rates: after each H level (``dropout``), after the last one, before
        the encoders' FC (``fc_dropout``, default ``dropout``), and after the
        decoder's hidden layer (``decoder_dropout``): CNNHD's CMU model drops 0.5
        at the last two, 0.2 elsewhere."""
        self.dropout = float(dropout)
        self.fc_dropout = None if fc_dropout is None else float(fc_dropout)
        self.decoder_dropout = float(decoder_dropout)
        for name in ("dropout", "fc_dropout", "decoder_dropout"):
            value = getattr(self, name)
            if value is not None and not 0 <= value < 1:
                raise ValueError(f"{name} must be in [0, 1), got {value}")

    @property
    def encoder_dropouts(self):
        """``(dropout, fc_dropout)`` as the encoders apply them."""
        return self.dropout, self.dropout if self.fc_dropout is None else self.fc_dropout

    def _make_layers(self, sk):
        # Validated by HierarchicalEncoder, which they are passed to.
        chosen = {k: v for k, v in (("implementations", self.implementations),
                                    ("inference_implementations",
                                     self.inference_implementations)) if v is not None}
        dropout, fc_dropout = self.encoder_dropouts
        common = dict(units=self.feature_units, dropout=dropout, fc_dropout=fc_dropout,
                      negative_slope=self.negative_slope, dtype=self.precision)
        if self.encoder_type == "chm":
            h = build_hierarchy(sk, self.used_dims)
            self.hierarchy = h

            def make(name):
                return HierarchicalEncoder(
                    h.h1_inputs, h.h2_inputs, h.h3_inputs, filters=self.filters,
                    kernel_size=self.kernel_size, name=name, **common, **chosen)
        else:
            if chosen:
                raise ValueError(f"{', '.join(chosen)} choose the H levels' implementations of "
                                 f"the 'chm' encoder; encoder_type='cem' has none")

            def make(name):
                return ConvEncoder2D(name=name, **common)
        self.long_encoder = make("long_encoder")
        self.short_encoder = make("short_encoder")
        self.decoder_hidden = keras.layers.Dense(self.decoder_units, name="decoder_hidden",
                                                 dtype=self.precision)
        # No layer (and no RNG state in checkpoints) at the default rate 0.
        self.decoder_dropout_layer = (
            keras.layers.Dropout(self.decoder_dropout, name="decoder_dropout",
                                 dtype=self.precision) if self.decoder_dropout > 0 else None)
        self.decoder_output = keras.layers.Dense(self.num_dims, name="decoder_output",
                                                 dtype=self.precision)

    def build(self, input_shape):
        self._check_shape(input_shape)
        batch = input_shape[0]
        self.long_encoder.build((batch, self.observed_frames, self.num_dims))
        self.short_encoder.build((batch, self.short_window, self.num_dims))
        self.decoder_hidden.build((batch, 2 * self.feature_units))
        self.decoder_output.build((batch, self.decoder_units))
        self.built = True

    def _check_shape(self, shape):
        shape = tuple(shape)
        if len(shape) != 3 or shape[1] != self.observed_frames or shape[2] != self.num_dims:
            raise ValueError(
                f"CHA expects normalised frames [batch, {self.observed_frames}, "
                f"{self.num_dims}], got shape {shape}")

    def decode_step(self, long_feature, window, training=None, prepared=None):
        """One step of Eq. 4/5: the frame after ``window``'s last frame."""
        kwargs = {} if prepared is None else {"prepared": prepared}
        short_feature = self.short_encoder(window, training=training, **kwargs)
        return self._decode(long_feature, short_feature, self._last_frame(window), training)

    @staticmethod
    def _last_frame(window):
        # The last frame by a slice and a reshape (the same values): LiteRT's
        # XNNPACK runs those, not an indexing slice that drops the axis.
        return ops.reshape(window[:, -1:, :], (-1, window.shape[-1]))

    def _decode(self, long_feature, short_feature, last, training=None):
        """Eq. 4/5's decoder: the frame after ``last`` ``[B, d]``, the window's last."""
        h = self.decoder_hidden(ops.concatenate([long_feature, short_feature], axis=-1))
        h = ops.leaky_relu(h, negative_slope=self.negative_slope)
        if self.decoder_dropout_layer is not None:
            h = self.decoder_dropout_layer(h, training=training)
        return last + ops.cast(self.decoder_output(h), last.dtype)

    def call(self, inputs, training=None):
        self._check_shape(inputs.shape)
        long_feature = self.long_encoder(inputs, training=training)
        # The short window and the predictions share one buffer: step k reads
        # frames [k, k + C) and writes frame k + C, so the window slides over
        # the model's own outputs without being rebuilt (Eq. 1 to 5).
        c = self.short_window
        buffer = ops.pad(inputs[:, -c:, :], [[0, 0], [0, self.horizon], [0, 0]])
        chm = self.encoder_type == "chm"
        # The sliding rollout reuses outputs computed without dropout.
        dropping = training and max(*self.encoder_dropouts, self.decoder_dropout) > 0
        sliding = chm and self.reuse_convolutions and not dropping
        # The H levels' weights are prepared (cast / fused) once for all 25 steps.
        if sliding and not training:
            return self._rollout_sliding(buffer, long_feature, self.rollout_weights())
        weights = (self.short_encoder.prepare_weights(training=bool(training) and not sliding)
                   if chm else None)
        if sliding:
            return self._rollout_sliding(buffer, long_feature, weights, by="outputs")

        def step(k, buf):
            window = self._window(buf, k)
            return self._write(buf, k, self.decode_step(long_feature, window, training, weights))

        if self.rollout == "unrolled":
            for k in range(self.horizon):
                buffer = step(k, buffer)
        else:
            buffer = ops.fori_loop(0, self.horizon, step, buffer)
        return buffer[:, c:, :]

    @property
    def slides_by_taps(self):
        """Whether the inference rollout slides by tap products (``slide_by``; the
        form needs the unrolled rollout and a long enough short window)."""
        return (self.slide_by == "tap_products" and self.encoder_type == "chm"
                and self.rollout == "unrolled"
                and tap_slide.fits(self.short_encoder, self.short_window))

    def rollout_weights(self):
        """The short encoder's inference weights in the form the sliding rollout
        computes with (prepared once for its 25 steps)."""
        if self.slides_by_taps:
            return self.short_encoder.prepare_tap_weights()
        return self.short_encoder.prepare_weights()

    def _rollout_sliding(self, buffer, long_feature, weights, first_window=None, by=None):
        """Rollout whose short encoder reuses the previous step's work: by tap
        products (``slides_by_taps``, ``cha_tf.tap_slide.TapSlider``) or by the
        level outputs (``HierarchicalEncoder.slide_window``); ``by="outputs"``
        forces the latter. ``weights``: in that form (``rollout_weights()``);
        ``first_window``: the first window's ``(feature, levels or slider)``
        when the caller has them (``cha_tf.streaming.stream_step``). Returns the
        ``horizon`` predicted frames ``[B, horizon, d]``."""
        encoder = self.short_encoder
        taps = self.slides_by_taps and by != "outputs"
        window = self._window(buffer, 0)
        if first_window is None:
            if taps:
                slider = tap_slide.TapSlider(encoder, weights, self.short_window)
                first_window = (slider.start(window), slider)
            else:
                first_window = encoder.encode_window(window, weights)
        feature, levels = first_window
        if taps:
            return self._rollout_taps(self._last_frame(window), long_feature, feature, levels)
        buffer = self._write(buffer, 0, self._decode(long_feature, feature,
                                                     self._last_frame(window)))

        def step(k, state):
            buf, levels = state
            window = self._window(buf, k)
            feature, levels = encoder.slide_window(levels, window, weights)
            frame = self._decode(long_feature, feature, self._last_frame(window))
            return self._write(buf, k, frame), levels

        state = (buffer, levels)
        if self.rollout == "unrolled":
            for k in range(1, self.horizon):
                state = step(k, state)
        else:
            state = ops.fori_loop(1, self.horizon, step, state)
        return state[0][:, self.short_window:, :]

    def _rollout_taps(self, last, long_feature, feature, slider):
        """The rollout by tap products (``TapSlider``): a step reads only the frame
        the previous one wrote, so the frames are kept as a list (no buffer to
        write into and slice the window from: LiteRT ops that cost time). The heads
        of the windows ahead are computed in batches (``precompute_heads``): those
        that read only the seed first, then, whenever a window's head is not known,
        every head the frames so far give (windows 9-16 and 17-24 of 25)."""
        frames = [self._decode(long_feature, feature, last)]
        for _ in range(1, self.horizon):
            if slider.start_frame + 1 not in slider.heads:  # the next window's head
                slider.precompute_heads(slider.start_frame + self.short_window,
                                        last=self.horizon - 1)
            feature = slider.slide(ops.reshape(frames[-1], (-1, 1, self.num_dims)))
            frames.append(self._decode(long_feature, feature, frames[-1]))
        # Reshapes, not [:, None] (a LiteRT slice op each).
        return tap_slide.concat_rows([ops.reshape(f, (-1, 1, self.num_dims)) for f in frames])

    def _window(self, buffer, k):
        window = ops.slice(buffer, (0, k, 0), (ops.shape(buffer)[0], self.short_window,
                                               self.num_dims))
        # Keep the static frame count when the batch is unknown (SavedModel
        # signatures): the sliding levels plan their recomputation with it.
        return ops.reshape(window, (-1, self.short_window, self.num_dims))

    def _write(self, buffer, k, frame):
        # Write frame k + C; the slot still holds zeros, so adding it through a
        # one-hot mask is exact and differentiable.
        slot = ops.one_hot(k + self.short_window, self.short_window + self.horizon,
                           dtype=frame.dtype)
        return buffer + slot[None, :, None] * frame[:, None, :]

    def compute_output_shape(self, input_shape):
        return (input_shape[0], self.horizon, self.num_dims)

    def prediction_loss(self, y_true, y_pred):
        """Per-example D-loss (Eq. 11), ``[batch]``."""
        return d_loss(y_true, y_pred, self.eta, self.distance)

    def l2_weights(self):
        """The weights of Eq. 10's L2 term: every trainable kernel (biases excluded).
        A decoupled weight decay (``Trainer(weight_decay=)``) shrinks the same ones."""
        return [w for w in self.trainable_weights if "bias" not in w.path]

    def regularization_loss(self):
        """Eq. 10's L2 term over every kernel (biases excluded)."""
        return l2_penalty(self.l2_weights(), self.l2)

    def get_config(self):
        return {
            "name": self.name, "trainable": self.trainable,
            "skeleton": self.skeleton, "used_dims": self.used_dims,
            "observed_frames": self.observed_frames, "short_window": self.short_window,
            "horizon": self.horizon, "filters": list(self.filters),
            "feature_units": self.feature_units, "decoder_units": self.decoder_units,
            "kernel_size": self.kernel_size, "dropout": self.dropout,
            "fc_dropout": self.fc_dropout, "decoder_dropout": self.decoder_dropout,
            "negative_slope": self.negative_slope, "eta": self.eta, "l2": self.l2,
            "distance": self.distance, "encoder_type": self.encoder_type,
            "rollout": self.rollout, "reuse_convolutions": self.reuse_convolutions,
            "precision": self.precision, "implementations": self.implementations,
            "inference_implementations": self.inference_implementations,
        }

    @classmethod
    def from_config(cls, config):
        return cls(**config)
