"""The effect plan: what a bake simulates for a plant and a target scene, with reasons."""
