"""gdc_jax.apps."""
