"""Image encodings and the atlas."""
