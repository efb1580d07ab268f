"""Survey assembly: clock sync, pose interpolation, scan freshness, aggregation windows."""
