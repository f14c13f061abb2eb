"""limrsf.fusion."""
