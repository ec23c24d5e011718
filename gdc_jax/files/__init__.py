"""gdc_jax.files."""
