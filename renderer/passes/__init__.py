"""The passes of a frame, one per module: shadow (sun shadow map), sky (background), geometry
(the plants and the ground, every level of detail), one_sample (small plants at one sample
inside a multisampled frame), tonemap (exposure, curve, read-back).
Each takes the Renderer (its context, programs and cached targets) and what it draws."""
