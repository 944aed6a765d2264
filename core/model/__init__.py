"""Scene, settings and presets, the report and errors; thread pools."""
