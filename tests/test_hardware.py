"""cha_tf.hardware: the CPU's model and native bf16 products, read from /proc/cpuinfo."""

from cha_tf.hardware import bf16_matmul_units, bf16_warning, cpu_info

EPYC = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC
flags\t\t: fpu sse sse2 avx avx2 fma
processor\t: 1
model name\t: AMD EPYC
flags\t\t: fpu sse sse2 avx avx2 fma
"""
SAPPHIRE = """processor\t: 0
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu avx2 avx512f avx512_bf16 amx_bf16 amx_tile
"""


def _write(tmp_path, text):
    path = tmp_path / "cpuinfo"
    path.write_text(text)
    return str(path)


def test_cpu_info_reads_the_first_cpu(tmp_path):
    info = cpu_info(_write(tmp_path, EPYC))
    assert info["model"] == "AMD EPYC"
    assert info["flags"] == ["avx", "avx2", "fma", "fpu", "sse", "sse2"]


def test_bf16_units_and_warning_follow_the_flags(tmp_path):
    epyc, xeon = cpu_info(_write(tmp_path, EPYC)), cpu_info(_write(tmp_path, SAPPHIRE))
    assert bf16_matmul_units(epyc) == []
    assert bf16_matmul_units(xeon) == ["amx_bf16", "avx512_bf16"]
    warning = bf16_warning("mixed_bfloat16", epyc)
    assert "AMD EPYC" in warning and "amx_bf16" in warning and "--precision=float32" in warning
    assert bf16_warning("mixed_bfloat16", xeon) is None
    assert bf16_warning("float32", epyc) is None


def test_unreadable_cpuinfo_is_unknown_not_bf16_less(tmp_path):
    info = cpu_info(str(tmp_path / "absent"))
    assert info["flags"] is None
    assert bf16_matmul_units(info) is None
    assert bf16_warning("mixed_bfloat16", info) is None
