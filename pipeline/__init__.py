"""plantbake: plant models -> relightable billboard-cloud USD assets."""
__version__ = "0.1.0"
