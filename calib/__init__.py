"""limrsf.calib."""
