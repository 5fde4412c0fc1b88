"""Cleanup stage (pymeshlab): ``cleanup_plant(plant, settings) -> Plant``."""
