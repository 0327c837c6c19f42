"""mcloc baselines package."""
