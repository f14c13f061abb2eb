"""limrsf.mr_client."""
