"""Per-computation XLA options for GDCNet's jitted functions (never global flags).

XLA's CPU backend (jaxlib 0.10) hands 3×3 convolutions with 32 or more
channels to YNNPACK by default (``xla_cpu_experimental_ynn_fusion_type``).
For GDCNet's shapes XLA's own Eigen convolution is faster on the 2-core AVX2
CPU we measured (float32, medians of 3–7 calls after warm-up, quiet machine;
see benchmarks/__init__.py):

  one 3×3 conv, 256², C = 32:          YNNPACK 39 GFLOP/s, Eigen 66 GFLOP/s
  one 3×3 conv, 256², C = 64:          YNNPACK 66 GFLOP/s, Eigen 76 GFLOP/s
  GDCNet w32 d16, one 256² image:      1.07 s → 0.59 s
  GDCNet w64 d16, one 256² image:      2.68 s → 2.09 s
  train step, default config (w64 d16, 16 × 96²):  51.5 s → 16.9 s

So every jitted network computation (inference apply, train and eval
steps, for GDCNet and the dilated architecture alike) is compiled with :func:`compiler_options`, which turns the YNNPACK fusions
off for that computation only, through ``jax.jit(..., compiler_options=)``.
The library sets no ``XLA_FLAGS``: other JAX code in the same process is
untouched.

On other backends, or a jaxlib that does not know the option (it would
refuse to compile), :func:`compiler_options` returns ``{}``: XLA's defaults.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

# The option and its value: an empty list of library fusion types.
CPU_CONV_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def compiler_options() -> dict[str, str]:
  """Options for jax.jit(compiler_options=...) of GDCNet computations ({} off CPU)."""
  if jax.default_backend() != "cpu":
    return {}
  try:
    jax.jit(lambda x: x + 1).lower(jnp.zeros(1)).compile(compiler_options=CPU_CONV_OPTIONS)
  except Exception:  # pylint: disable=broad-except  # an unknown option: keep XLA's defaults
    return {}
  return dict(CPU_CONV_OPTIONS)


def jit(fn, **kwargs):
  """jax.jit(fn, **kwargs) with this module's compiler options."""
  return jax.jit(fn, compiler_options=compiler_options(), **kwargs)
