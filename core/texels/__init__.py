"""The texel stages: raster, gather, adaptive fill, dilation, seams."""
