"""Lightmap unwrapping (xatlas in a worker process)."""
