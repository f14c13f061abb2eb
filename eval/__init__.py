"""limrsf.eval."""
