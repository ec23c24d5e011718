"""gdc_jax.core."""
