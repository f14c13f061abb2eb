"""limrsf.mesh."""
