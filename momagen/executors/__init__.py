"""Empty by design: where generation runs (local processes, a Ray cluster) with resumable,
crash-safe runs comes here (issue 20)."""
