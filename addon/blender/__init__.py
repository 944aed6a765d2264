"""The only crossing between bpy and numpy: lightmap UVs in, Scene out, images back in.

Everything that is read from or written to Blender data goes through bulk ``foreach_get`` /
``foreach_set`` in these modules (and nowhere else in ``addon/``); loops run over objects and
materials only, never over vertices or texels.

- :mod:`.mesh`: bulk reads of mesh geometry, world transforms and areas
- :mod:`.uvs`: the "Lightmap" UV layers (unwrap, sizing, snapshot and restore)
- :mod:`.materials`: the material node interpreter and image pixels
- :mod:`.lights`: Blender lights in Cycles' units
- :mod:`.world`: the world colour
- :mod:`.scene`: the evaluated depsgraph read into a :class:`Scene`
- :mod:`.images`: the baked images written, saved and claimed (atlas, encodings)
- :mod:`.clear`: removing what bakes added
"""
