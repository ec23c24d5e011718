"""Quantization, residual and the consistency check."""

import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings

from gdc_jax.core import quantize


def test_quantize_rounds_and_clips():
  h = np.array([-3.0, 0.2, 0.6, 254.7, 300.0])
  np.testing.assert_array_equal(quantize.quantize(h), [0, 0, 1, 255, 255])
  np.testing.assert_array_equal(quantize.quantize(h, bits=4), [0, 0, 1, 15, 15])
  assert quantize.to_uint(h).dtype == np.uint8
  assert quantize.to_uint(h * 100, bits=16).dtype == np.uint16


def test_bad_bits():
  with pytest.raises(ValueError, match="bits"):
    quantize.max_level(0)


@settings(max_examples=50, deadline=None)
@given(hnp.arrays(np.float64, (4, 5), elements=st.floats(0, 255)))
def test_residual_in_half_cell_and_consistency(h):
  r = quantize.residual(h)
  assert np.all(np.abs(r) <= 0.5)
  gray = quantize.quantize(h)
  assert quantize.is_consistent(h, gray)


def test_consistency_detects_a_wrong_level_and_honours_mask():
  gray = np.array([[3.0, 4.0]])
  restored = np.array([[3.2, 5.1]])
  assert not quantize.is_consistent(restored, gray)
  assert quantize.is_consistent(restored, gray, mask=np.array([[True, False]]))
