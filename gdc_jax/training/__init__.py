"""gdc_jax.training."""
