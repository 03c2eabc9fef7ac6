"""The custom training loop: one ``tf.function`` step under a tf.distribute strategy.

Why not ``model.fit``: with TF 2.21+/Keras 3.16, ``fit`` under
MultiWorkerMirroredStrategy lets PerReplica values reach Keras and fails, while
a loop that computes gradients inside ``strategy.run`` and applies them with the
Keras optimizer (which all-reduces them) works on one device, several devices
and several workers alike.

The loop checkpoints model, optimizer, step (which is the whole window
sampler state, see ``data_utils.windows.TrainWindowSampler``) with
``tf.train.CheckpointManager``, resumes automatically, saves on SIGTERM/SIGINT,
stops on a non-finite loss without overwriting the last good checkpoint, and
writes TensorBoard scalars. The optimizer and its schedule are
``cha_tf.optimization``'s, the threads and strategy ``cha_tf.runtime``'s, the
run directory's lock and checkpoint state ``cha_tf.run_dir``'s.
"""

import math
import os
import signal
import time

import tensorflow as tf
from tensorflow.core.protobuf import trackable_object_graph_pb2

from cha_tf import run_dir
from cha_tf.optimization import LR_SCHEDULES, adam_optimizer, learning_rate_schedule  # noqa: F401
from cha_tf.preset import assign_weights
from cha_tf.progress import Throughput, format_duration
from cha_tf.predictors import keras_predictor
from cha_tf.run_config import EVALUATED_DIR, HISTORY_FILE, append_jsonl, read_jsonl
# Re-exported: the schedule, optimizer and runtime pieces live in modules of their own.
from cha_tf.runtime import (evaluation_shards, make_strategy, resolve_threads,  # noqa: F401
                            set_threads, split_cpu_devices, worker_info)

__all__ = ["make_strategy", "Trainer", "TrainingDiverged", "restore_latest", "evaluation_shards",
           "split_cpu_devices", "set_threads", "resolve_threads", "LR_SCHEDULES",
           "learning_rate_schedule", "adam_optimizer"]


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite."""


def checkpoint_root_children(path):
    """The names of the objects saved at the top of checkpoint ``path`` (its
    root node's children in the object graph, e.g. ``model``, ``step``)."""
    graph = trackable_object_graph_pb2.TrackableObjectGraph()
    graph.ParseFromString(tf.train.load_checkpoint(path).get_tensor("_CHECKPOINTABLE_OBJECT_GRAPH"))
    return {child.local_name for child in graph.nodes[0].children}


def restore_latest(checkpoint, manager, log=print, optional=("seed_states",),
                   on_unreadable=None):
    """Restore the newest readable checkpoint; returns its path or None.

    A checkpoint that cannot be read (e.g. the machine died while it was being
    copied elsewhere, or a file was truncated) is reported, passed to
    ``on_unreadable`` (if given) and skipped in favour of the one before it.
    Children named in ``optional`` (dropout RNG states) may be absent from
    checkpoints written by older versions.
    """
    children = checkpoint._trackable_children()  # pylint: disable=protected-access
    required = tf.train.Checkpoint(**{k: v for k, v in children.items()
                                      if k not in optional and k != "save_counter"})
    extra = {k: v for k, v in children.items() if k in optional}
    for path in reversed(manager.checkpoints):
        try:
            # Each partial Checkpoint reads only its own part of the file;
            # expect_partial() says so, or TF logs every other value in it as
            # "could not be found in the restored object" when the status goes.
            required.restore(path).assert_existing_objects_matched().expect_partial()
            if extra:
                saved = checkpoint_root_children(path)
                present = [k for k in extra if k in saved]
                if present:
                    tf.train.Checkpoint(**{k: extra[k] for k in present}).restore(
                        path).assert_existing_objects_matched().expect_partial()
                missing = sorted(set(extra) - set(present))
                if missing:
                    log(f"note: {path} predates saving {', '.join(missing)}; continuing without")
            return path
        except run_dir.unreadable_checkpoint_errors() as e:
            log(f"warning: checkpoint {path} is unreadable ({type(e).__name__}: "
                f"{(str(e).splitlines() or [''])[0][:200]}); trying the previous one")
            if on_unreadable is not None:
                on_unreadable(path)
    return None


class Trainer:
    """Trains a model built by ``model_fn`` on windows from ``sampler``.

    Args:
      model_fn: builds the (unbuilt) CHA model; called under the strategy scope.
      sampler: a ``TrainWindowSampler`` (``batch_at(step, batch)`` and ``window``).
      model_dir: checkpoints go to ``model_dir/checkpoints``, TensorBoard logs to
        ``model_dir/logs``, per-step metrics to ``model_dir/metrics.jsonl``.
      observed_frames: frames of each window given to the model.
      learning_rate: Adam's learning rate, a float or a Keras schedule of the
        optimizer step (``learning_rate_schedule``).
      weight_decay: decoupled weight decay of the kernels (``adam_optimizer``;
        0, the default, is the paper's plain Adam).
      batch_size, iterations: global batch, total steps.
      checkpoint_every, eval_every, log_every: intervals in steps (0 = never).
      evaluate_fn: ``predictor -> result dict`` (``data_utils.evaluate``), run
        every ``eval_every`` steps and at the end; appended to
        ``eval_history.jsonl``. A ``"validation"`` entry (the same format, for a
        held-out split) is logged too and is what
        ``run_config.best_validation_step`` selects on.
      strategy: a ``tf.distribute.Strategy``.
      max_to_keep: checkpoints kept.
      keep_evaluated: also keep the model weights of every evaluated step in
        ``checkpoints/evaluated/ckpt-N`` (weights only, no optimizer state: 80 MB
        for the full model), beyond ``max_to_keep``, so that each step of the
        evaluation history can be evaluated again, exported or published.
      jit_compile: compile the step with XLA.
      init_weights: optional ``{weight key: array}`` (keys as
        ``cha_tf.pretrained.weight_key``) that start a run whose ``model_dir``
        has no checkpoint yet: a warm start from another run's or a pretrained
        folder's weights, with a fresh optimizer and step 0. Ignored once the
        run has a checkpoint.
      eval_shards: the evaluation predictor's ``keras_predictor(shards=)``
        (``evaluation_shards`` of the thread pools); the errors it gives equal
        one shard's up to float rounding.
    """

    def __init__(self, model_fn, sampler, model_dir, observed_frames=50, learning_rate=5e-5,
                 batch_size=16, iterations=1000, checkpoint_every=100, eval_every=0,
                 log_every=10, evaluate_fn=None, strategy=None, max_to_keep=5,
                 jit_compile=False, log=None, init_weights=None, keep_evaluated=True,
                 eval_shards=1, weight_decay=0.0):
        self.sampler = sampler
        if int(eval_shards) < 1:
            raise ValueError(f"eval_shards must be >= 1, got {eval_shards}")
        self.eval_shards = int(eval_shards)
        self._predictor = None
        self.keep_evaluated = bool(keep_evaluated)
        self.init_weights = init_weights
        self.model_dir = model_dir
        self.observed_frames = observed_frames
        self.batch_size = int(batch_size)
        self.iterations = int(iterations)
        self.checkpoint_every = int(checkpoint_every)
        self.eval_every = int(eval_every)
        self.log_every = max(1, int(log_every))
        self.evaluate_fn = evaluate_fn
        self.strategy = strategy or tf.distribute.get_strategy()
        self.log = log or (lambda msg: print(msg, flush=True))
        _, self.worker_index, self.is_chief = worker_info()
        replicas = self.strategy.num_replicas_in_sync
        if self.batch_size % replicas:
            raise ValueError(
                f"--batch={self.batch_size} is not divisible by the {replicas} replicas")
        self.per_replica_batch = self.batch_size // replicas
        self._stop_signal = None

        with self.strategy.scope():
            self.model = model_fn()
            self.model.build((None, observed_frames, sampler.num_dims))
            self.optimizer = adam_optimizer(self.model, learning_rate, weight_decay)
            self.step = tf.Variable(0, dtype=tf.int64, trainable=False, name="step")
        # Dropout's random-generator states are variables too but not weights;
        # checkpointing them makes a resumed run draw the same masks.
        weight_ids = {id(w) for w in self.model.weights}
        self.seed_states = [v for v in self.model.variables if id(v) not in weight_ids]
        self.checkpoint = tf.train.Checkpoint(model=self.model, optimizer=self.optimizer,
                                              step=self.step, seed_states=self.seed_states)
        # Other workers keep their own copy, in a folder of their own.
        own_dir = model_dir if self.is_chief else os.path.join(
            model_dir, f"worker-{self.worker_index}")
        self.run_lock = run_dir.acquire(own_dir, what=own_dir)
        run_dir.remove_leftovers(own_dir, self.log)
        self.max_to_keep = max_to_keep
        self._open_manager(os.path.join(own_dir, "checkpoints"))
        self._train_step = self._make_train_step(jit_compile)

    # ----------------------------------------------------------------- input
    def _dataset_fn(self, start_step):
        sampler, per, window = self.sampler, self.per_replica_batch, self.sampler.window
        dims = sampler.num_dims

        def fn(ctx):
            replicas_here = self.strategy.num_replicas_in_sync // ctx.num_input_pipelines
            first = ctx.input_pipeline_id * replicas_here

            def draw(step, k):
                batch = sampler.batch_at(int(step), self.batch_size)
                return batch[(first + int(k)) * per:(first + int(k) + 1) * per]

            def element(step, k):
                x = tf.numpy_function(draw, [step, k], tf.float32, stateful=False)
                x.set_shape((per, window, dims))
                return x

            steps = tf.data.Dataset.range(start_step, self.iterations)
            ds = steps.flat_map(lambda s: tf.data.Dataset.range(replicas_here).map(
                lambda k: (s, k)))
            ds = ds.map(element, num_parallel_calls=1, deterministic=True)
            options = tf.data.Options()
            options.experimental_distribute.auto_shard_policy = (
                tf.data.experimental.AutoShardPolicy.OFF)
            return ds.with_options(options).prefetch(4)

        return self.strategy.distribute_datasets_from_function(fn)

    # ------------------------------------------------------------------ step
    def _make_train_step(self, jit_compile):
        model, optimizer, n_obs = self.model, self.optimizer, self.observed_frames
        global_batch = float(self.batch_size)
        replicas = float(self.strategy.num_replicas_in_sync)

        def replica_step(batch):
            observed, future = batch[:, :n_obs], batch[:, n_obs:]
            with tf.GradientTape() as tape:
                pred = model(observed, training=True)
                per_example = model.prediction_loss(future, pred)
                data_loss = tf.reduce_sum(per_example) / global_batch
                reg = model.regularization_loss()
                loss = data_loss + reg / replicas
            variables = model.trainable_variables
            grads = tape.gradient(loss, variables)
            optimizer.apply_gradients(zip(grads, variables))
            return data_loss, reg / replicas

        compiled_step = tf.function(replica_step, jit_compile=True) if jit_compile else replica_step

        @tf.function
        def train_step(iterator):
            data_loss, reg = self.strategy.run(compiled_step, args=(next(iterator),))
            sum_ = tf.distribute.ReduceOp.SUM
            return (self.strategy.reduce(sum_, data_loss, axis=None),
                    self.strategy.reduce(sum_, reg, axis=None))

        return train_step

    # ------------------------------------------------------------- signals
    def _on_signal(self, signum, frame):
        self._stop_signal = signal.Signals(signum).name

    def _install_signals(self):
        previous = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                previous[sig] = signal.signal(sig, self._on_signal)
            except ValueError:  # not the main thread
                pass
        return previous

    def _open_manager(self, ckpt_dir):
        """The checkpoint manager of ``ckpt_dir``, after making its state file name
        the checkpoints on disk (``run_dir.repair_checkpoint_state``)."""
        run_dir.repair_checkpoint_state(ckpt_dir, self.log)
        self.manager = tf.train.CheckpointManager(self.checkpoint, ckpt_dir,
                                                  max_to_keep=self.max_to_keep)

    # ------------------------------------------------------------- running
    def restore(self):
        """Restore the newest readable checkpoint (setting aside unreadable ones, so
        that no ``ckpt-N`` is ever written over), or the initial weights."""
        unreadable = []
        had_checkpoints = list(self.manager.checkpoints)
        path = restore_latest(self.checkpoint, self.manager, self.log,
                              on_unreadable=unreadable.append)
        if path and unreadable:
            # Newer than the one resumed from: kept aside, so that the steps
            # trained again never write over them, and not read again.
            for bad in unreadable:
                run_dir.set_aside_unreadable(bad, self.log)
            self._open_manager(self.manager.directory)
        if path:
            self.log(f"resumed from {path} at step {int(self.step.numpy())}")
            if self.init_weights is not None:
                self.log("note: the run has checkpoints, so its initial weights are not used")
        elif had_checkpoints:
            # Left exactly as they are: starting over beside them would delete them.
            raise run_dir.RunDirectoryError(
                f"no readable checkpoint in {self.manager.directory}; move it away to start "
                "over (or use another --model_dir)")
        elif self.init_weights is not None:
            assign_weights(self.model, self.init_weights, "the initial weights")
        return path

    def current_learning_rate(self):
        """The learning rate of the optimizer's next step (after its last one)."""
        lr = self.optimizer.learning_rate
        return float(lr.numpy() if hasattr(lr, "numpy") else lr)

    def save(self):
        """Checkpoint the current step; never over an existing ``ckpt-N``."""
        step = int(self.step.numpy())
        target = os.path.join(self.manager.directory, f"ckpt-{step}")
        if tf.io.gfile.exists(target + ".index"):
            raise run_dir.RunDirectoryError(
                f"{target} exists already and would be written over; move it away first")
        try:
            return self.manager.save(checkpoint_number=step)
        except tf.errors.OpError as e:  # e.g. ResourceExhaustedError: the disk is full
            run_dir.remove_leftovers(os.path.dirname(self.manager.directory), self.log)
            why = (e.message.splitlines() or [""])[0].rsplit(";", 1)[-1].strip() or type(e).__name__
            raise run_dir.RunDirectoryError(
                f"could not write checkpoint {target} ({why}); the last complete one is "
                f"{self.manager.latest_checkpoint or 'none'}: make room and rerun the same "
                "command to resume") from None

    def _keep_weights(self, step):
        prefix = os.path.join(self.manager.directory, EVALUATED_DIR, f"ckpt-{int(step)}")
        if not tf.io.gfile.exists(prefix + ".index"):
            weights_only = tf.train.Checkpoint(model=self.model)
            # Created before write() so the file has it, as a save() would:
            # loaders assert that every object of theirs is in the file.
            weights_only.save_counter.assign(1)
            weights_only.write(prefix)

    def predictor(self):
        """The model's inference function (dropout off), made once and reused by
        every evaluation: it reads the model's variables, so it follows the
        training, and it is traced once for the run (any batch size) instead of
        once per evaluation (``benchmarks/evaluation.py``); its batches are
        split into ``eval_shards`` parts forecast at once."""
        if self._predictor is None:
            self._predictor = keras_predictor(self.model, shards=self.eval_shards)
        return self._predictor

    def evaluate(self, step, writer):
        if not self.evaluate_fn:
            return None
        result = self.evaluate_fn(self.predictor())
        result["step"] = int(step)
        if self.is_chief:
            append_jsonl(os.path.join(self.model_dir, HISTORY_FILE), result)
            if writer is not None:
                with writer.as_default(step=step):
                    for name, entry in list(result["actions"].items()) + [
                            ("average", result["average"])]:
                        for ms, v in zip(result["horizons_ms"], entry.get("mean", [])):
                            tf.summary.scalar(f"eval_{result['protocol']}/{name}/{ms}ms", v)
                    validation = result.get("validation") or {}
                    for ms, v in zip(result["horizons_ms"],
                                     (validation.get("average") or {}).get("mean", [])):
                        tf.summary.scalar(
                            f"validation_{validation.get('protocol', result['protocol'])}"
                            f"/average/{ms}ms", v)
                writer.flush()
        if self.is_chief and self.keep_evaluated:
            self._keep_weights(step)
        avg = result["average"].get("mean")
        if avg:
            self.log(f"eval step {step}: average Euler error "
                     + " ".join(f"{ms}ms={v:.3f}" for ms, v in zip(result["horizons_ms"], avg)))
        validation = result.get("validation") or {}
        avg = (validation.get("average") or {}).get("mean")
        if avg:
            self.log(f"eval step {step}: validation ({validation.get('holdout')}, "
                     f"{validation.get('protocol')}) average "
                     + " ".join(f"{ms}ms={v:.3f}" for ms, v in zip(result["horizons_ms"], avg)))
        return result

    def _evaluation_missing(self, step):
        """Whether the restored ``step`` was due an evaluation (a multiple of
        ``eval_every``, or the last step) that the history does not hold: a
        machine that dies between a checkpoint and its evaluation would
        otherwise lose that evaluation, and with it a ``best_validation``
        candidate, for good."""
        if not (self.evaluate_fn and self.eval_every and self.is_chief and step > 0):
            return False
        if step % self.eval_every and step != self.iterations:
            return False
        history = read_jsonl(os.path.join(self.model_dir, HISTORY_FILE))
        return not any(entry.get("step") == step for entry in history)

    def run(self, restored=False):
        """Train to ``iterations``; returns a summary dict (``status`` says how it ended).
        ``restored``: ``restore()`` was called already (train.py does, to record the
        step it resumes from before it trains)."""
        if not restored:
            self.restore()
        start = int(self.step.numpy())
        catch_up = self._evaluation_missing(start)
        if start >= self.iterations and not catch_up:
            self.log(f"already at step {start} >= --iterations={self.iterations}; nothing to do")
            return {"status": "complete", "step": start}
        writer = None
        if self.is_chief:
            writer = tf.summary.create_file_writer(os.path.join(self.model_dir, "logs"))
        # Installed before the catch-up evaluation, so that a SIGTERM during it
        # also ends with the clean message (after the evaluation is recorded).
        previous = self._install_signals()
        t0, clock = time.time(), Throughput(start, self.batch_size)
        try:
            status, evaluated = self._train_steps(start, catch_up, writer, clock)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        step = int(self.step.numpy())
        if self.manager.latest_checkpoint is None or not self.manager.latest_checkpoint.endswith(
                f"-{step}"):
            self.save()
        elapsed = time.time() - t0
        if status == "interrupted":
            self.log(f"stopped by {self._stop_signal} at step {step}; checkpoint saved to "
                     f"{self.manager.latest_checkpoint}; run the same command to resume")
        elif self.eval_every and evaluated != step:
            self.evaluate(step, writer)
        if writer is not None:
            writer.flush()
        return {"status": status, "step": step, "seconds": elapsed,
                "samples_per_second": clock.mean_rate(),
                "checkpoint": self.manager.latest_checkpoint}

    def _train_steps(self, start, catch_up, writer, clock):
        """The steps from ``start`` (after the evaluation a resumed ``start`` lacks);
        ``(status, the last step evaluated)``."""
        status, evaluated = "complete", None
        if catch_up:
            self.log(f"step {start} is due an evaluation that {HISTORY_FILE} lacks (the last "
                     f"start ended after its checkpoint, before its evaluation); "
                     f"evaluating it now")
            self.evaluate(start, writer)
            evaluated = start
            if self._stop_signal:
                status = "interrupted"
        end = self.iterations if status == "complete" else start
        iterator = iter(self._dataset_fn(start)) if end > start else None
        for step in range(start, end):
            data_loss, reg = self._train_step(iterator)
            loss, reg = float(data_loss.numpy()), float(reg.numpy())
            if not math.isfinite(loss) or not math.isfinite(reg):
                raise TrainingDiverged(
                    f"loss became non-finite at step {step + 1} (D-loss {loss}, L2 term "
                    f"{reg}); stopping without saving. Last good checkpoint: "
                    f"{self.manager.latest_checkpoint or 'none'}. Try a lower --lr.")
            self.step.assign(step + 1)
            done = step + 1
            clock.tick(done)
            if done % self.log_every == 0 or done == self.iterations:
                self._log_progress(done, loss, reg, clock, writer)
            if self.checkpoint_every and done % self.checkpoint_every == 0:
                self.save()
            if self.eval_every and done % self.eval_every == 0:
                with clock.evaluation():
                    self.evaluate(done, writer)
                evaluated = done
            if self._stop_signal:
                return "interrupted", evaluated
        return status, evaluated

    def _log_progress(self, done, loss, reg, clock, writer):
        """The progress line of step ``done`` (the recent rate and the time left,
        ``cha_tf.progress``), and (chief) its ``metrics.jsonl`` record and TensorBoard
        scalars."""
        rate = clock.rate()
        left = clock.seconds_left(done, self.iterations, self.eval_every)
        lr = self.current_learning_rate()
        self.log(f"step {done}/{self.iterations}  loss {loss:.4f}  l2 {reg:.4f}  lr {lr:.3g}  "
                 + (f"{rate:.1f} samples/s  ETA {format_duration(left)}" if rate
                    else "warming up"))
        if not self.is_chief:
            return
        append_jsonl(os.path.join(self.model_dir, "metrics.jsonl"),
                     {"step": done, "loss": loss, "l2": reg, "lr": lr, "samples_per_s": rate,
                      "time": time.time()})
        with writer.as_default(step=done):
            tf.summary.scalar("train/d_loss", loss)
            tf.summary.scalar("train/l2", reg)
            tf.summary.scalar("train/learning_rate", lr)
            if rate:
                tf.summary.scalar("train/samples_per_second", rate)
