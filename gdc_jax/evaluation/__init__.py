"""gdc_jax.evaluation."""
