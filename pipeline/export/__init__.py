"""Export stage: USD component assets, forest scenes, and reading assets back."""
