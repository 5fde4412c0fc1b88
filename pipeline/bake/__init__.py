"""Bake stage: colour and SH textures per billboard, mip chains, atlases."""
