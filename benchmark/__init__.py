"""mcloc benchmark package."""
