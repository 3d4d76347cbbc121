"""buddydrone controllers package."""
