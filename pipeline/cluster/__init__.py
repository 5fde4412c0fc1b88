"""Cluster stage: a plant -> a billboard cloud (planes with an error bound, no face lost)."""
