"""buddydrone mission package."""
