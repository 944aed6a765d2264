"""Bulk reads of mesh geometry (vertices, loop triangles, UVs, corner normals) and the world
transforms and areas computed from them."""

from __future__ import annotations

import numpy as np


def mesh_geometry(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertex positions and loop triangles of ``mesh``.

    Returns
    -------
    co : (v, 3) float64
    tri_vertices : (t, 3) int64
    tri_loops : (t, 3) int64
    tri_material : (t,) int64
    """
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    tris = mesh.loop_triangles
    n = len(tris)
    tri_vertices = np.empty(n * 3, dtype=np.int32)
    tri_loops = np.empty(n * 3, dtype=np.int32)
    tri_material = np.empty(n, dtype=np.int32)
    if n:
        tris.foreach_get("vertices", tri_vertices)
        tris.foreach_get("loops", tri_loops)
        tris.foreach_get("material_index", tri_material)
    return (
        co.reshape(-1, 3).astype(np.float64),
        tri_vertices.reshape(-1, 3).astype(np.int64),
        tri_loops.reshape(-1, 3).astype(np.int64),
        tri_material.astype(np.int64),
    )


def loop_uvs(mesh, name: str) -> np.ndarray | None:
    """(n_loops, 2) float64 UVs of the layer ``name``, or None if the mesh has no such layer."""
    layer = mesh.uv_layers.get(name)
    if layer is None:
        return None
    buf = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    if len(buf):
        layer.uv.foreach_get("vector", buf)
    return buf.reshape(-1, 2).astype(np.float64)


def corner_normals(mesh) -> np.ndarray | None:
    """(n_loops, 3) float64 shading normal of each face corner (smooth shading, sharp edges
    and custom normals as Cycles shades with them), or None if the mesh has no faces."""
    normals = getattr(mesh, "corner_normals", None)
    if normals is None or len(mesh.loops) == 0:
        return None
    buf = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    normals.foreach_get("vector", buf)
    return buf.reshape(-1, 3).astype(np.float64)


def world_normals(normals: np.ndarray, matrix) -> np.ndarray:
    """Normals (..., 3) through the inverse transpose of ``matrix``'s 3 x 3 part, unit length
    (zero where the matrix is singular or the normal vanishes)."""
    m = np.array(matrix, dtype=np.float64).reshape(4, 4)[:3, :3]
    try:
        inv = np.linalg.inv(m)
    except np.linalg.LinAlgError:
        return np.zeros_like(normals)
    out = normals @ inv
    length = np.linalg.norm(out, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(length > 1e-300, out / length, 0.0)
    return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)


def uv_area(uvs: np.ndarray) -> float:
    """Total unsigned area of (t, 3, 2) UV triangles."""
    if len(uvs) == 0:
        return 0.0
    e1 = uvs[:, 1] - uvs[:, 0]
    e2 = uvs[:, 2] - uvs[:, 0]
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def to_world(co: np.ndarray, matrix) -> np.ndarray:
    m = np.array(matrix, dtype=np.float64).reshape(4, 4)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN / inf corners are dropped later
        return co @ m[:3, :3].T + m[:3, 3]


def finite_rows(triangles: np.ndarray) -> np.ndarray:
    """(t,) bool: the (t, 3, k) triangles whose corners are all finite (no NaN or infinity)."""
    return np.isfinite(triangles).all(axis=tuple(range(1, triangles.ndim)))


def surface_area(triangles: np.ndarray) -> float:
    """Total area of the finite ones of (t, 3, 3) triangles."""
    triangles = triangles[finite_rows(triangles)]
    if len(triangles) == 0:
        return 0.0
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    return float(0.5 * np.linalg.norm(cross, axis=1).sum())


def world_area(obj, depsgraph) -> float:
    """World-space surface area of ``obj`` after its modifiers."""
    obj_eval = obj.evaluated_get(depsgraph)
    co, tri_v, _, _ = mesh_geometry(obj_eval.data)
    return surface_area(to_world(co, obj_eval.matrix_world)[tri_v])

