"""`limrsf audit`: the per-session stages over many sessions on all cores or an existing Dask cluster, and one
report over all of them (limrsf.audit.runner.run_audit)."""
