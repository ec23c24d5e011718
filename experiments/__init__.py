"""The experiments (in the checkout, not the wheel): absl mains, recipes, configs and studies."""
