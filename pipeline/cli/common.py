"""Helpers the thin commands share (the option vocabularies live in ``pipeline.cli.options``)."""
from __future__ import annotations

from pathlib import Path

from pipeline.cleanup import cleanup_plant
from pipeline.load import load_plant
from pipeline.model import Plant


def load_clean(path: str | Path) -> Plant:
    """The first two stages as a bake runs them: ``load_plant`` then ``cleanup_plant`` with
    default settings (cleanup also groups leaf faces into cards: ``Plant.leaf_id``)."""
    return cleanup_plant(load_plant(path))
