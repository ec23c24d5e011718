"""gdc_jax.restoration."""
