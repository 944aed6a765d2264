"""Albedo from Principled BSDFs and image textures."""
