"""Procedural example plants made by the project itself."""
