"""Where training and inference run: thread pools, logical devices, the tf.distribute strategy.

``resolve_threads`` / ``set_threads`` size TensorFlow's pools for the machine
(one thread per op on small machines for training, every core per op for
inference), ``evaluation_shards`` splits the periodic evaluation's batches to
keep the cores busy, ``make_strategy`` picks the strategy and ``worker_info``
reads the worker's role from ``TF_CONFIG``. TensorFlow is imported by the
functions that touch it, so that ``resolve_threads`` and ``worker_info`` (and a
run that is refused before any training) do not load it.
"""

import json
import os
import sys

from cha_tf.choices import STRATEGIES

__all__ = ["SMALL_MACHINE_CORES", "resolve_threads", "set_threads", "evaluation_shards",
           "split_cpu_devices", "make_strategy", "worker_info"]

SMALL_MACHINE_CORES = 4


def resolve_threads(intra_op=0, inter_op=-1, workload="training", cores=None):
    """The ``(intra_op, inter_op)`` pool sizes ``set_threads`` applies (0: TensorFlow's default).

    ``intra_op`` 0 and ``inter_op`` -1 mean automatic. On machines with at most
    4 cores, automatic is, for ``workload="training"``, one thread per op and
    one op per core (the step's graph has many independent ops, and splitting
    small ops across cores costs more than it gains: 1:2 trained 1.0-1.4x as
    fast in fp32 and ~1.5x in bf16 as TensorFlow's 2:1 on 2 cores,
    ``benchmarks/speed.py --thread_settings``); for ``"inference"`` (a forecast
    is a chain of dependent ops) every core for each op, one op at a time,
    whose batch-1 latency was the best measured. An explicit ``intra_op`` with
    automatic ``inter_op`` shares the cores out (training) or runs one op at a
    time (inference). Larger machines keep TensorFlow's defaults.
    """
    if workload not in ("training", "inference"):
        raise ValueError(f"workload must be 'training' or 'inference', got {workload!r}")
    if intra_op < 0 or inter_op < -1:
        raise ValueError(f"threads must be >= 0 and inter-op threads >= -1, got "
                         f"{intra_op} and {inter_op}")
    cores = cores or os.cpu_count() or 1
    if inter_op != -1:
        if workload == "training" and cores <= SMALL_MACHINE_CORES and intra_op == 0 and inter_op:
            intra_op = max(1, cores // inter_op)
        return intra_op, inter_op
    if cores > SMALL_MACHINE_CORES:
        return intra_op, 0
    if workload == "inference":
        return intra_op, 1
    intra_op = intra_op or 1
    return intra_op, max(1, cores // intra_op)


def set_threads(intra_op=0, inter_op=-1, workload="training"):
    """Size TensorFlow's thread pools (``resolve_threads``); call before any TensorFlow work.

    ``intra_op``: threads inside one op (0: automatic). ``inter_op``: ops run
    at once (-1: automatic; 0: TensorFlow's default). Returns the
    ``(intra_op, inter_op)`` set, 0 meaning TensorFlow's default.
    """
    import tensorflow as tf
    intra_op, inter_op = resolve_threads(intra_op, inter_op, workload)
    try:
        if intra_op:
            tf.config.threading.set_intra_op_parallelism_threads(intra_op)
        if inter_op:
            tf.config.threading.set_inter_op_parallelism_threads(inter_op)
    except RuntimeError:
        # TensorFlow already ran in this process (a program that trains or
        # evaluates twice, a notebook): its pools stay as they are.
        have = (tf.config.threading.get_intra_op_parallelism_threads(),
                tf.config.threading.get_inter_op_parallelism_threads())
        if have != (intra_op, inter_op):
            print(f"note: TensorFlow is already initialised in this process; its thread pools "
                  f"stay {have[0] or 'default'}:{have[1] or 'default'} (intra:inter-op), not "
                  f"{intra_op or 'default'}:{inter_op or 'default'}", file=sys.stderr, flush=True)
        return have
    return intra_op, inter_op


def evaluation_shards(intra_op, inter_op):
    """Batch shards for the periodic evaluation's predictor under the pools ``set_threads`` set.

    With one thread per op (training's automatic setting on small machines) a
    forecast keeps a second core busy only where its ops are independent (H2 /
    H3 nodes); ``keras_predictor(shards=n)`` with one shard per inter-op thread
    keeps every core busy in between: a full H3.6M evaluation
    with S11 validation, 1.19x faster on 2 cores (``benchmarks/evaluation.py``,
    ``results/speed/epyc_avx2/evaluation_sharded_h36m.json``). Otherwise 1.
    """
    return int(inter_op) if intra_op == 1 and inter_op > 1 else 1


def split_cpu_devices(n):
    """Expose the CPU as ``n`` logical devices (to run MirroredStrategy on a CPU)."""
    if n and n > 1:
        import tensorflow as tf
        cpus = tf.config.list_physical_devices("CPU")
        tf.config.set_logical_device_configuration(
            cpus[0], [tf.config.LogicalDeviceConfiguration() for _ in range(n)])


def make_strategy(name):
    """``default`` | ``mirrored`` | ``multi_worker`` (reads ``TF_CONFIG``)."""
    import tensorflow as tf
    if name == "default":
        return tf.distribute.get_strategy()
    if name == "mirrored":
        gpus = tf.config.list_logical_devices("GPU")
        devices = [d.name for d in gpus] or [d.name for d in tf.config.list_logical_devices("CPU")]
        return tf.distribute.MirroredStrategy(devices=devices)
    if name == "multi_worker":
        if not os.environ.get("TF_CONFIG"):
            raise ValueError("--strategy=multi_worker needs the TF_CONFIG environment variable")
        return tf.distribute.MultiWorkerMirroredStrategy()
    raise ValueError(f"unknown strategy {name!r}; expected one of {', '.join(STRATEGIES)}")


def worker_info():
    """(task type, index, is_chief) from ``TF_CONFIG`` (chief when unset)."""
    cfg = json.loads(os.environ.get("TF_CONFIG") or "{}")
    task = cfg.get("task", {})
    ttype, index = task.get("type", "chief"), int(task.get("index", 0))
    cluster = cfg.get("cluster", {})
    is_chief = ttype == "chief" or (ttype == "worker" and index == 0 and "chief" not in cluster)
    return ttype, index, is_chief
