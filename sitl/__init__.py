"""buddydrone sitl package."""
