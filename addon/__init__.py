"""Blender side of Radiosity Baker: registration of properties, operators and panels."""

from __future__ import annotations

import bpy

from . import operators, panels, pipeline, properties

MODULES = (properties, operators, panels)
"""Registered in this order; unregistered in the exact reverse order."""

_added_pointers: list[tuple[type, str]] = []
_registered_classes: list[type] = []


def is_registered() -> bool:
    """True between :func:`register` and :func:`unregister`."""
    return bool(_registered_classes)


def register() -> None:
    """Register every module's ``CLASSES`` and add the ``radiosity`` pointer properties."""
    if is_registered():
        return
    try:
        for module in MODULES:
            for cls in module.CLASSES:
                bpy.utils.register_class(cls)
                _registered_classes.append(cls)
        for owner, attr, group in properties.POINTERS:
            setattr(owner, attr, bpy.props.PointerProperty(type=group))
            _added_pointers.append((owner, attr))
        from . import cli  # noqa: PLC0415 - cli imports this package

        cli.register_cli()  # `blender -c radiosity_bake ...`
    except Exception:
        unregister()
        raise


def unregister() -> None:
    """Undo :func:`register` exactly: remove the pointers it added, then its classes reversed."""
    from . import cli  # noqa: PLC0415 - cli imports this package

    cli.unregister_cli()
    pipeline.forget_last_bake()
    while _added_pointers:
        owner, attr = _added_pointers.pop()
        if hasattr(owner, attr):
            delattr(owner, attr)
    while _registered_classes:
        bpy.utils.unregister_class(_registered_classes.pop())
