"""mcloc walker package."""
