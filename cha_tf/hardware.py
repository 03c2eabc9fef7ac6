"""What this machine's CPU can do, for choosing (and reporting) a precision.

bfloat16 training (``--precision=mixed_bfloat16``) is only fast where the CPU
multiplies bfloat16 matrices natively: Intel AMX (``amx_bf16``) or AVX-512 BF16
(``avx512_bf16``). Elsewhere the bf16 products are emulated and the bf16 mode
trains no faster than float32: on a 2-core AVX2 AMD EPYC 0.96x float32's
samples/s at batch 16 and 1.10x at batch 64 (0.19x before the H levels trained
through im2col products, whose bf16 convolutions had no fast kernel there).
``benchmarks/speed.py`` measures both; README, Performance.
"""

import os
import platform

__all__ = ["BF16_MATMUL_FLAGS", "cpu_info", "bf16_matmul_units", "bf16_warning", "cpu_record"]

# /proc/cpuinfo flags of native bfloat16 matrix products.
BF16_MATMUL_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_info(path=None):
    """``{"model": str, "flags": [..]}`` of the first CPU listed in ``path``.

    ``path`` defaults to ``$CHA_CPUINFO`` or ``/proc/cpuinfo`` (the variable lets
    tests and users describe another machine).

    Where the file cannot be read (not Linux) the model comes from
    ``platform.processor()`` and ``flags`` is ``None`` (unknown, not empty).
    """
    path = path or os.environ.get("CHA_CPUINFO") or "/proc/cpuinfo"
    model, flags = None, None
    try:
        with open(path) as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and model is None:
                    model = value.strip()
                elif key == "flags" and flags is None:
                    flags = sorted(set(value.split()))
                if model is not None and flags is not None:
                    break
    except OSError:
        pass
    return {"model": model or platform.processor() or None, "flags": flags}


def bf16_matmul_units(info=None):
    """The native bf16 product flags this CPU has (``[]``: none; ``None``: unknown)."""
    info = cpu_info() if info is None else info
    if info.get("flags") is None:
        return None
    return [f for f in BF16_MATMUL_FLAGS if f in info["flags"]]


def bf16_warning(precision, info=None):
    """A warning for ``precision="mixed_bfloat16"`` on a CPU without bf16 units, else None."""
    if precision != "mixed_bfloat16":
        return None
    info = cpu_info() if info is None else info
    units = bf16_matmul_units(info)
    if units is None or units:
        return None
    return (f"--precision=mixed_bfloat16 on a CPU without native bfloat16 products "
            f"({info.get('model') or 'unknown model'}: none of {', '.join(BF16_MATMUL_FLAGS)} "
            f"in its flags): its bf16 products are emulated and training is likely no faster "
            f"than with --precision=float32 (0.96x-1.10x measured on an AVX2 AMD EPYC), "
            f"with bf16 rounding; `python benchmarks/speed.py --only=train` times both here")


def cpu_record(path=None):
    """What a benchmark records of the CPU: model, cores, the vector units that
    decide bf16 / int8 speed, and which of them multiply bf16 / int8 natively."""
    info = cpu_info(path)
    wanted = ("avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16",
              "amx_int8")
    flags = info["flags"]
    return {"cpu_model": info["model"], "cores": os.cpu_count(),
            "vector_flags": None if flags is None else [f for f in wanted if f in flags],
            "bf16_matmul_units": bf16_matmul_units(info),
            "int8_dot_product_units": None if flags is None else
            [f for f in ("avx512_vnni", "avx_vnni", "amx_int8") if f in flags]}
