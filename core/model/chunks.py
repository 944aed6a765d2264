"""Work sizes: how much the vectorised stages take at a time.

Each bounds the temporaries of one step (the arrays made per item, times the items), not the
result; none changes what a stage computes (the tests trace small sizes too), only its peak
memory and how often it reports progress. Each stage names what its items are where it uses
one of these.
"""

# items per step whose temporaries are about 100 bytes each: the final gather's rays (their
# directions, hits and looked-up radiosities), the rasteriser's texel-triangle candidates
# (about 250 MB of temporaries), chart overlap pairs, texture samples, links evaluated at
# once, coincident-face candidates
STEP_BLOCK = 1 << 20
# rays per tracer call of the visibility tests (each ray's origin, direction, segment and
# hit: about 60 bytes, over several sample rays per pair)
TRACE_BLOCK = 1 << 18
# points per step that each cast a fan of rays (hidden tests, the ray transport's evaluation
# points: their rays, hits and entries come to about 40 bytes a ray). Traced all at once, the
# rays, hits and normals of a 1M-patch scene's 3M rule points at 16 rays each were the 1M
# bake's peak (14.5 GiB RSS, sampled)
POINT_BLOCK = 1 << 16
# texel points per block of a batched texel call (settings.threads blocks at once: the unit
# of the texels' parallel work and random streams)
TEXEL_BLOCK = 1 << 15
# pairs per step whose temporaries are a few tens of bytes each: the dense gather's
# point-source pairs, the numpy tracer's ray-triangle pairs
PAIR_BLOCK = 2_000_000
# point-cluster tests of shaft culling per step
SHAFT_BLOCK = 4_000_000
