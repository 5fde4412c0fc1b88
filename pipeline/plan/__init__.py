"""The effect plan: what a bake simulates for a plant and a target scene, with reasons.

The stage's entry point and settings are re-exported here; everything else is imported from
its own module.
"""
from pipeline.plan.effects import QUALITY_PRESETS, SceneProfile, load_scene_profile, make_plan, format_plan

__all__ = ["QUALITY_PRESETS", "SceneProfile", "load_scene_profile", "make_plan", "format_plan"]
