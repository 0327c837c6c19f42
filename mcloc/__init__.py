"""Project-wide pieces that every mcloc package shares (the error base)."""
