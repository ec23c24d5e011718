"""Speed of GDCNet against PyTorch and against the machine's matmul limit.

Entry point: ``python -m benchmarks.run`` (see benchmarks/run.py); modules:
flops (hand-counted FLOPs), timing (medians and spread), torch_peer (the same
network in PyTorch, weights copied from Flax), suite (the measurements),
report (ratios, table, JSON).

What the measurements said on a 2-core AVX2 CPU (AMD EPYC, no AVX-512, no
bf16 units; jax 0.10.2, torch 2.13.0+cpu):
  * Per pixel, one network call runs at about the same GFLOP/s from 128² to
    1024² windows and from batch 1 to 4, so the inference lever is the tile
    overlap: restore's windows overlap by 2·halo = 86 px at d = 16, and with
    512² windows a 1024² image costs 9 windows (2.25× its pixels); a 1024²
    window costs 1.
  * XLA CPU lowers the 3×3 convolutions to its Eigen kernel; the library
    fusion flags (--xla_cpu_experimental_{ynn,xnn,onednn}_fusion_type=
    INDIVIDUAL_CONVOLUTION, --xla_cpu_use_onednn) leave the convolutions
    unchanged in the optimized HLO of this jaxlib, so no flag is set.
  * dtype=bfloat16 is no faster on this CPU (no native bf16), so float32
    stays the default; bf16 is for accelerators (not measured here).
"""
