"""limrsf.drivers."""
