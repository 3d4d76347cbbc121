"""buddydrone perception package."""
