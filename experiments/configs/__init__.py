"""The ml_collections configs of the mains: default.py, and variants that override a few fields."""
