"""limrsf.datasets."""
