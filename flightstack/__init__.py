"""buddydrone flightstack package."""
