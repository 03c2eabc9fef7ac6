"""LiteRT (``.tflite``) forecasters for CPUs and edge devices.

  python -m cha_tf.export --model_dir=RUN --export_dir=BASE --format=litert \\
      [--litert_variants=fp32,float16,int8]

writes ``BASE/N/`` (next free version, atomically, as the SavedModel export) with,
per weight variant,

- ``forecast_{variant}.tflite``: ``seed`` ``[1, 50, D]`` raw expmap frames ->
  ``prediction`` ``[1, 25, D]`` raw frames, the normalisation inside (as the
  SavedModel's ``serving_default``, for one sequence);
- ``stream_{variant}.tflite``: one frame and the stream's state in, the forecast
  and the next state out (``cha_tf.streaming``; ``cha_tf.Forecaster`` runs it);

and ``metadata.json`` (the SavedModel's metadata plus each file's variant).

Variants: ``fp32``; ``float16`` weights (half the file; the interpreter computes
in float32); ``int8``, dynamic-range quantisation (int8 weights per output
channel, activations quantised per batch at run time, integer products): a
quarter of the file, which is what lets one rollout step's weights stay in a
CPU's cache. The graph converted is the SavedModel's with the variables frozen
into constants (converting the SavedModel itself keeps them as resource
variables that the file does not hold: a file under 1 MB whose outputs are NaN),
float32 compute, and inference implementations chosen for the LiteRT runtime
(XNNPACK): H1 as one ``dense`` convolution, H2 / H3 one convolution per node
(``per_node``), 1,925 ops per H3.6M forecast against 3,016 with the SavedModel's
(2026-12-21, a 2-core AVX2 AMD EPYC); each encoder's output FC as one flat
product (``HierarchicalEncoder.feature_layout``), which int8 quantises per
output unit (the per-frame batched product got one scale for all its weights:
+0.012 Euler error at 80 ms). ``benchmarks/litert_parity.py`` measures the
variants' accuracy, ``benchmarks/latency.py`` their speed (docs/performance.md).
"""

import json
import os

import numpy as np
import tensorflow as tf

from cha_tf.choices import LITERT_VARIANTS

__all__ = ["VARIANTS", "LITERT_IMPLEMENTATIONS", "LiteRTModel", "convert", "export_litert",
           "litert_model"]

VARIANTS = LITERT_VARIANTS
LITERT_IMPLEMENTATIONS = ("dense", "per_node", "per_node")
METADATA_FILE = "metadata.json"


def litert_model(model):
    """A float32 copy of ``model`` (same weights, same function) for the LiteRT
    graph: ``LITERT_IMPLEMENTATIONS``, the unrolled rollout (XNNPACK runs no
    loop) sliding by tap products, and flat output FCs."""
    from cha_tf.model import CHA
    config = dict(model.get_config(), precision="float32", rollout="unrolled")
    if model.encoder_type == "chm":
        config["inference_implementations"] = list(LITERT_IMPLEMENTATIONS)
    copy = CHA.from_config(config)
    copy.build((1, model.observed_frames, model.num_dims))
    copy.set_weights(model.get_weights())
    if model.encoder_type == "chm":
        for encoder in (copy.long_encoder, copy.short_encoder):
            encoder.feature_layout = "flat"  # per-unit int8 scales (HierarchicalEncoder)
        copy.slide_by = "tap_products"  # fewer multiply-adds per rollout step (CHA)
    return copy


def convert(concrete_function, variant):
    """``.tflite`` bytes of a concrete function, its variables frozen into constants."""
    from tensorflow.python.framework.convert_to_constants import (
        convert_variables_to_constants_v2)
    if variant not in VARIANTS:
        raise ValueError(f"LiteRT variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
    frozen = convert_variables_to_constants_v2(concrete_function)
    # A trackable object makes the converter write the signature (names of inputs
    # and outputs); the frozen function holds no variables for it to track.
    converter = tf.lite.TFLiteConverter.from_concrete_functions([frozen], tf.Module())
    if variant != "fp32":
        converter.optimizations = [tf.lite.Optimize.DEFAULT]
    if variant == "float16":
        converter.target_spec.supported_types = [tf.float16]
    return converter.convert()


def _functions(model, stats, dataset):
    """The forecast and stream concrete functions of a LiteRT copy of ``model``, and
    the module that holds the copy (the functions reference its variables weakly:
    keep it alive while converting)."""
    from cha_tf.serving import ServingModule
    module = ServingModule(litert_model(model), stats, dataset, metadata_path=None)
    seed = tf.TensorSpec([1, module.observed_frames_value, module.num_raw_dims], tf.float32,
                         name="seed")
    forecast = tf.function(lambda seed: {"prediction": module.forecast_raw(seed)},
                           input_signature=[seed])
    functions = {"forecast": forecast.get_concrete_function()}
    if model.encoder_type == "chm":
        functions["stream"] = tf.function(
            module.stream_outputs, input_signature=module.stream_specs(batch=1)
        ).get_concrete_function()
    return functions, module


def export_litert(model, stats, dataset, export_base, version=None, extra_metadata=None,
                  variants=None, progress=print):
    """Write the LiteRT files of ``model`` to ``export_base/version``; returns its path."""
    from cha_tf.serving import build_metadata, write_version
    variants = list(variants or VARIANTS)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants:
        raise ValueError(f"--litert_variants must be some of {', '.join(VARIANTS)}, got "
                         f"{','.join(variants)}")
    # ``module`` holds the copy whose variables the functions read: alive until
    # this function returns, after the conversions.
    functions, module = _functions(model, stats, dataset)
    meta = build_metadata(model, stats, dataset, dict(extra_metadata or {}, format="litert"))
    if "stream" in functions:  # the copy's state (CHA.slide_by), not the model's
        meta["stream_state"] = build_metadata(module.model, stats, dataset)["stream_state"]

    def write(out):
        meta["files"] = {}
        for variant in variants:
            for kind, function in functions.items():
                name = f"{kind}_{variant}.tflite"
                blob = convert(function, variant)
                with open(os.path.join(out, name), "wb") as f:
                    f.write(blob)
                # The frozen graph's outputs are output_0, output_1, ... in the
                # flattening order of the function's output dict (sorted keys).
                outputs = sorted(function.structured_outputs)
                meta["files"][name] = {"kind": kind, "variant": variant, "bytes": len(blob),
                                       "outputs": outputs}
                if progress:
                    progress(f"  {name}: {len(blob) / 1e6:.1f} MB")
        with open(os.path.join(out, METADATA_FILE), "w") as f:
            json.dump(meta, f, indent=1)

    return write_version(export_base, version, write)


def _interpreter_class():
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        raise ImportError("LiteRT files run with the ai-edge-litert interpreter: "
                          "pip install 'cha-tf[litert]' (or ai-edge-litert)") from None
    return Interpreter


class LiteRTModel:
    """One exported ``.tflite`` file behind numpy calls, with the input checks the
    file's graph leaves out (shapes, finite values).

    Args:
      path: a ``forecast_*.tflite`` or ``stream_*.tflite`` of ``export_litert``;
        its ``metadata.json`` is read from the same folder.
      num_threads: interpreter threads (default: the machine's cores).
    """

    def __init__(self, path, num_threads=None):
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: no such LiteRT file")
        meta_path = os.path.join(os.path.dirname(path), METADATA_FILE)
        if not os.path.isfile(meta_path):
            raise FileNotFoundError(f"{path}: no {METADATA_FILE} beside it: not a cha_tf "
                                    "LiteRT export (python -m cha_tf.export --format=litert)")
        with open(meta_path) as f:
            self.metadata = json.load(f)
        self.path = path
        entry = self.metadata.get("files", {}).get(os.path.basename(path))
        if entry is None:
            raise ValueError(f"{path}: not one of the files its {METADATA_FILE} lists")
        self.kind, self.variant, self._outputs = entry["kind"], entry["variant"], entry["outputs"]
        self.num_threads = int(num_threads or os.cpu_count() or 1)
        self.interpreter = _interpreter_class()(model_path=path, num_threads=self.num_threads)
        self.runner = self.interpreter.get_signature_runner()
        self.num_raw_dims = int(self.metadata["num_raw_dims"])
        self.observed_frames = int(self.metadata["observed_frames"])

    def _check(self, array, name, shape):
        array = np.asarray(array, np.float32)
        if array.shape[1:] != tuple(shape) or array.ndim != len(shape) + 1:
            raise ValueError(f"{self.path}: {name} must be [batch, "
                             f"{', '.join(map(str, shape))}], got shape {array.shape}")
        if not np.isfinite(array).all():
            raise ValueError(f"{self.path}: {name} must be finite: NaN or inf in it")
        return array

    def forecast(self, seed):
        """Raw ``[batch, 50, D]`` -> raw ``[batch, 25, D]`` (``forecast_*`` files)."""
        if self.kind != "forecast":
            raise ValueError(f"{self.path} is a {self.kind} file; forecast() needs forecast_*")
        seed = self._check(seed, "seed", (self.observed_frames, self.num_raw_dims))
        # The file's graph is for batch 1 (a batch-free graph takes a third more
        # ops and ran slower); a batch runs as that many batch-1 calls.
        return np.concatenate([self._run(seed=s[None])["prediction"] for s in seed])

    def _run(self, **inputs):
        out = self.runner(**inputs)
        # Copies: the runner's arrays are the interpreter's buffers, which the next
        # call overwrites (and a resize may not move while they are referenced).
        return {self._outputs[int(k.rsplit("_", 1)[1])]: np.array(v) for k, v in out.items()}

    def stream_step(self, frame, state):
        """``(raw prediction [1, 25, D], next state)`` (``stream_*`` files)."""
        if self.kind != "stream":
            raise ValueError(f"{self.path} is a {self.kind} file; stream_step() needs stream_*")
        frame = self._check(frame, "frame", (self.num_raw_dims,))
        out = self._run(frame=frame, **state)
        prediction = out.pop("prediction")
        return prediction, out
