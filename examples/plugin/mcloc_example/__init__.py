"""An example mcloc localizer plugin package (see docs/plugins.md)."""
