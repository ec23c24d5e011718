"""gdc_jax.surfaces."""
