"""Blender lights and the back sides of emitters."""
