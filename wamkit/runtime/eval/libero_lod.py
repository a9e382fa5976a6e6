"""Simplified visual meshes for LIBERO's renderer (the frames only; physics never sees them).

LIBERO's scenes hold ~1 M mesh vertices (``libero_object/0``: 308 k visible faces), and a frame
rasterised on the CPU costs ~0.17 µs a face: ~55 ms at 128 × 128, where the physics of a
control step costs ~10 ms. The meshes are far finer than the frames: a grocery item of 15–86 k
faces covers a few hundred pixels. This module renders each *visual* mesh (a mesh geom in a
rendered group that collides with nothing) through a simplified copy:

1. its triangle corners are welded by (position, texture coordinate), so a triangle soup becomes
   an indexed mesh whose texture seams stay seams;
2. ``meshoptimizer``'s attribute-aware edge collapse (positions, texture coordinates and smooth
   normals in its error metric) removes faces until the surface moves by more than ``error``
   (relative to the mesh's extent), then goes on to ``max_faces`` faces while a second pass's error
   (measured from the first pass's mesh) stays under ``max_error`` — every kept vertex is an original vertex with its original
   texture coordinate, so textures stay in place;
3. normals are the welded surface's area-weighted vertex normals, except across a crease
   (> 60° from the simplified face's own normal), where the face normal is kept.

The result is written into the renderer's GPU copy only (``mjr_uploadMesh`` with the model's
mesh arrays swapped for the call and restored at once): the ``MjModel`` — collision, inertia,
ray casts — is untouched, and a full-mesh render is one :func:`restore_meshes` away.
Simplified meshes are cached by the content of the mesh and the settings
(``$WAMKIT_CACHE/libero/meshes``), so a scene's meshes are simplified once per machine.

    lod = apply_simplified_meshes(model, context)     # -> MeshReport (faces before / after)
    restore_meshes(model, context, lod.meshes)        # back to the full assets
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import torch

from wamkit.core.cache import TensorCache, cache_root, content_digest, fingerprint

LOD_VERSION = 1
DEFAULT_ERROR = 0.01  # relative to the mesh's extent: 1 mm on a 10 cm object, well under a pixel at 128 px
MAX_FACES = 2000  # then on to this many faces a mesh, while the error stays under MAX_ERROR
MAX_ERROR = 0.05
CREASE_DEG = 60.0
MIN_FACES = 64  # meshes smaller than this are drawn as they are
_MESH_GEOM = 7  # mjGEOM_MESH


MESH_MODES = ("simplified", "full")
MESHES_VAR = "WAMKIT_LIBERO_MESHES"


class MeshLodUnavailable(RuntimeError):
    """The simplifier (``meshoptimizer``) is not installed."""


def check_meshes(mode: str) -> str:
    if mode not in MESH_MODES:
        raise ValueError(f"LIBERO meshes {mode!r}: allowed {', '.join(MESH_MODES)}")
    return mode


def mesh_mode(mode: str | None = None) -> str:
    """``mode``, else ``$WAMKIT_LIBERO_MESHES``, else ``"simplified"`` — checked."""
    if mode is not None:
        return check_meshes(mode)
    env = os.environ.get(MESHES_VAR, "").strip()
    if env and env not in MESH_MODES:
        raise ValueError(f"{MESHES_VAR}={env!r}: allowed {', '.join(MESH_MODES)}")
    return env or "simplified"


def render_identity(mode: str | None = None) -> dict[str, Any]:
    """What LIBERO's frames depend on besides the scene and the image size (an evaluation records
    it and refuses to resume with other frames); nothing for the full assets (LIBERO's own frames,
    what evaluations before simplification rendered)."""
    mode = mesh_mode(mode)
    if mode == "full":
        return {}
    return {"meshes": mode, "lod": {"version": LOD_VERSION, **asdict(Simplification()),
                                    "meshoptimizer": simplifier_version()}}


@dataclass(frozen=True)
class Simplification:
    """How far meshes are simplified (see :func:`simplify_corners`)."""

    error: float = DEFAULT_ERROR
    max_faces: int = MAX_FACES
    max_error: float = MAX_ERROR
    crease_deg: float = CREASE_DEG


@dataclass(frozen=True)
class RenderMesh:
    """An indexed triangle mesh for the renderer.

    ``positions`` float32 [V, 3] and ``texcoords`` float32 [V, 2] (or None) per vertex;
    ``faces`` int32 [F, 3] into the vertices; ``normals`` float32 [N, 3] and ``face_normals``
    int32 [F, 3], each triangle corner's normal.
    """

    positions: np.ndarray
    texcoords: np.ndarray | None
    faces: np.ndarray
    normals: np.ndarray
    face_normals: np.ndarray

    @property
    def nface(self) -> int:
        return int(self.faces.shape[0])


@dataclass(frozen=True)
class MeshReport:
    """What :func:`apply_simplified_meshes` did: mesh ids replaced, faces before and after, and the
    seconds it took (simplifying, or reading the cache, and uploading)."""

    meshes: tuple[int, ...]
    faces_before: int
    faces_after: int
    seconds: float = 0.0


# --------------------------------------------------------------------------- reading a model's mesh


def mesh_corners(model: Any, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Mesh ``i`` of an ``MjModel`` as triangle corners: positions [3F, 3], normals [3F, 3],
    texture coordinates [3F, 2] (None for an untextured mesh), in face order."""
    fa, nf = int(model.mesh_faceadr[i]), int(model.mesh_facenum[i])
    pos = model.mesh_vert[int(model.mesh_vertadr[i]) + model.mesh_face[fa:fa + nf].ravel()]
    nrm = model.mesh_normal[int(model.mesh_normaladr[i]) + model.mesh_facenormal[fa:fa + nf].ravel()]
    ta = int(model.mesh_texcoordadr[i])
    tex = None if ta < 0 else model.mesh_texcoord[ta + model.mesh_facetexcoord[fa:fa + nf].ravel()]
    return (np.asarray(pos, np.float32), np.asarray(nrm, np.float32),
            None if tex is None else np.asarray(tex, np.float32))


def visual_meshes(model: Any, groups: Iterable[int]) -> list[int]:
    """Ids of the meshes that only non-colliding geoms of the rendered ``groups`` use."""
    rendered = {int(g) for g in groups}
    seen: dict[int, bool] = {}
    for g in range(model.ngeom):
        if int(model.geom_type[g]) != _MESH_GEOM:
            continue
        mid = int(model.geom_dataid[g])
        visual = (int(model.geom_group[g]) in rendered and not model.geom_contype[g]
                  and not model.geom_conaffinity[g])
        seen[mid] = seen.get(mid, True) and visual
    return sorted(m for m, ok in seen.items() if ok)


# --------------------------------------------------------------------------- simplifying


def _simplifier() -> Any:
    try:
        import meshoptimizer
    except ImportError:
        raise MeshLodUnavailable("simplified LIBERO meshes need the 'meshoptimizer' package (installed by "
                                 "the project's set-up: `make setup`); or render LIBERO's full meshes "
                                 f"({MESHES_VAR}=full, or meshes='full')") from None
    return meshoptimizer


def _collapse(tri: np.ndarray, positions: np.ndarray, attrs: np.ndarray, weights: list[float],
              error: float, target_faces: int = 0) -> np.ndarray:
    """``meshopt_simplifyWithAttributes`` down to ``target_faces`` or relative error ``error``,
    whichever comes first: the kept triangles
    uint32 [F', 3], indices into ``positions`` [V, 3]. (Called through ctypes with its C signature:
    the package's Python wrapper of this function declares no argument types.)"""
    import ctypes

    lib = _simplifier()._loader.lib
    fn = lib.meshopt_simplifyWithAttributes
    if not fn.argtypes:
        u32, f32 = ctypes.POINTER(ctypes.c_uint), ctypes.POINTER(ctypes.c_float)
        size = ctypes.c_size_t
        fn.argtypes = [u32, u32, size, f32, size, size, f32, size, f32, size, ctypes.POINTER(ctypes.c_ubyte),
                       size, ctypes.c_float, ctypes.c_uint, f32]
        fn.restype = size
    idx = np.ascontiguousarray(tri, np.uint32).ravel()
    pos = np.ascontiguousarray(positions, np.float32)
    att = np.ascontiguousarray(attrs, np.float32)
    w = np.ascontiguousarray(weights, np.float32)
    out = np.zeros(idx.size, np.uint32)
    p = lambda a, t: a.ctypes.data_as(ctypes.POINTER(t))  # noqa: E731
    n = fn(p(out, ctypes.c_uint), p(idx, ctypes.c_uint), idx.size, p(pos, ctypes.c_float), pos.shape[0], 12,
           p(att, ctypes.c_float), 4 * att.shape[1], p(w, ctypes.c_float), w.size, None, 3 * int(target_faces),
           float(error), 0, None)
    return out[:n].reshape(-1, 3)


def _normalise(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def simplify_corners(pos: np.ndarray, nrm: np.ndarray, tex: np.ndarray | None,
                     spec: Simplification = Simplification()) -> RenderMesh:
    """Simplify a mesh given as triangle corners (see :func:`mesh_corners`) to relative surface
    error ``spec.error``, then on to ``spec.max_faces`` faces while the error stays under
    ``spec.max_error``; ``error=0`` welds and re-indexes only (same triangles, same corner normals)."""
    error, max_faces, max_error = spec.error, spec.max_faces, spec.max_error
    nf = pos.shape[0] // 3
    key = pos if tex is None else np.hstack([pos, tex])
    welded, inv = np.unique(key, axis=0, return_inverse=True)
    tri = inv.reshape(nf, 3).astype(np.uint32)
    if error <= 0:
        return _compact(welded, tex is not None, tri, nrm.reshape(nf, 3, 3))
    # Area-weighted vertex normals of the welded surface (over corners sharing a position).
    _, pos_id = np.unique(pos, axis=0, return_inverse=True)
    p = pos.reshape(nf, 3, 3)
    area_n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    vn = np.zeros((pos_id.max() + 1, 3))
    np.add.at(vn, pos_id, np.repeat(area_n, 3, axis=0))
    vn = _normalise(vn).astype(np.float32)
    wel_normal = np.zeros((welded.shape[0], 3), np.float32)
    wel_normal[inv] = vn[pos_id]
    attrs = np.hstack([welded[:, 3:5], wel_normal]) if tex is not None else wel_normal
    weights = ([1.0, 1.0] if tex is not None else []) + [0.5, 0.5, 0.5]
    faces = _collapse(tri, welded[:, :3], attrs, weights, error)
    if max_faces and faces.shape[0] > max_faces and max_error > error:
        faces = _collapse(faces, welded[:, :3], attrs, weights, max_error, max_faces)
    # Corner normals: the smooth vertex normal unless it crosses a crease of the simplified face.
    q = welded[faces][..., :3]
    cross = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    area = np.linalg.norm(cross, axis=-1) > 0  # a collapse can leave a triangle on two copies of one position
    faces, cross = faces[area], cross[area]
    fn = _normalise(cross).astype(np.float32)
    cn = wel_normal[faces]  # [F, 3, 3]
    smooth = (cn * fn[:, None, :]).sum(-1, keepdims=True) >= np.cos(np.radians(spec.crease_deg))
    return _compact(welded, tex is not None, faces, np.where(smooth, cn, fn[:, None, :]))


def _compact(welded: np.ndarray, textured: bool, faces: np.ndarray, corner_normals: np.ndarray) -> RenderMesh:
    used, idx = np.unique(faces.ravel(), return_inverse=True)
    v = welded[used]
    normals, nidx = np.unique(np.asarray(corner_normals, np.float32).reshape(-1, 3), axis=0, return_inverse=True)
    return RenderMesh(positions=np.ascontiguousarray(v[:, :3], np.float32),
                      texcoords=np.ascontiguousarray(v[:, 3:5], np.float32) if textured else None,
                      faces=idx.reshape(-1, 3).astype(np.int32),
                      normals=np.ascontiguousarray(normals), face_normals=nidx.reshape(-1, 3).astype(np.int32))


def _as_tensors(mesh: RenderMesh) -> dict[str, torch.Tensor]:
    out = {"positions": mesh.positions, "faces": mesh.faces, "normals": mesh.normals,
           "face_normals": mesh.face_normals}
    if mesh.texcoords is not None:
        out["texcoords"] = mesh.texcoords
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in out.items()}


def simplified_mesh(model: Any, i: int, spec: Simplification = Simplification(),
                    cache: TensorCache | None = None) -> RenderMesh:
    """Mesh ``i`` of ``model`` simplified (see :func:`simplify_corners`), through ``cache``."""
    pos, nrm, tex = mesh_corners(model, i)

    def compute() -> dict[str, torch.Tensor]:
        return _as_tensors(simplify_corners(pos, nrm, tex, spec))

    if cache is None:
        t = compute()
    else:
        source = {"pos": torch.from_numpy(pos), "nrm": torch.from_numpy(nrm)}
        if tex is not None:
            source["tex"] = torch.from_numpy(tex)
        t = cache.get_or_compute({"mesh": content_digest(source)}, compute)
    return RenderMesh(positions=t["positions"].numpy(), faces=t["faces"].numpy(), normals=t["normals"].numpy(),
                      face_normals=t["face_normals"].numpy(),
                      texcoords=t["texcoords"].numpy() if "texcoords" in t else None)


def mesh_cache(spec: Simplification = Simplification(), root: str | os.PathLike[str] | None = None) -> TensorCache:
    """The cache of simplified meshes made with ``spec`` (default ``$WAMKIT_CACHE/libero/meshes``)."""
    base = Path(root) if root is not None else cache_root() / "libero" / "meshes"
    return TensorCache(base, producer=fingerprint("libero-mesh-lod", {**asdict(spec), "meshoptimizer": simplifier_version()},
                                                  version=LOD_VERSION))


def simplifier_version() -> str | None:
    """The installed ``meshoptimizer``'s version (None: not installed); part of the cache key and of
    :func:`render_identity`, since another version may collapse other edges."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("meshoptimizer")
    except PackageNotFoundError:
        return None


# --------------------------------------------------------------------------- the renderer's copy


_ARRAYS = ("mesh_vert", "mesh_normal", "mesh_texcoord", "mesh_face", "mesh_facenormal", "mesh_facetexcoord")
_COUNTS = ("mesh_vertnum", "mesh_normalnum", "mesh_texcoordnum", "mesh_facenum")


def fits(model: Any, i: int, mesh: RenderMesh) -> bool:
    """Whether ``mesh`` fits in mesh ``i``'s slots of the model's arrays (it is written there for
    the upload)."""
    nv, nf, nn = mesh.positions.shape[0], mesh.nface, mesh.normals.shape[0]
    ok = nv <= model.mesh_vertnum[i] and nn <= model.mesh_normalnum[i] and nf <= model.mesh_facenum[i]
    # the indices MuJoCo follows stay inside what is written (a damaged cache entry must not make it read past)
    ok = ok and mesh.faces.shape == (nf, 3) and mesh.face_normals.shape == (nf, 3) and mesh.positions.shape == (nv, 3)
    ok = ok and (nf == 0 or (0 <= mesh.faces.min() and mesh.faces.max() < nv
                             and 0 <= mesh.face_normals.min() and mesh.face_normals.max() < nn))
    textured = int(model.mesh_texcoordadr[i]) >= 0
    if textured != (mesh.texcoords is not None):  # a textured mesh needs its coordinates, an untextured none
        return False
    if textured:
        ok = ok and mesh.texcoords.shape == (nv, 2) and nv <= model.mesh_texcoordnum[i]
    return bool(ok)


def upload_mesh(model: Any, context: Any, i: int, mesh: RenderMesh) -> None:
    """Upload ``mesh`` as mesh ``i``'s renderer copy (``context``: an ``mjrContext``, current);
    the model's arrays hold it for the call only."""
    import mujoco

    if not fits(model, i, mesh):
        raise ValueError(f"mesh {i}: the simplified mesh ({mesh.positions.shape[0]} vertices, {mesh.nface} faces) "
                         f"is larger than the original's slots")
    va, na, ta, fa = (int(model.mesh_vertadr[i]), int(model.mesh_normaladr[i]), int(model.mesh_texcoordadr[i]),
                      int(model.mesh_faceadr[i]))
    nv, nf, nn = mesh.positions.shape[0], mesh.nface, mesh.normals.shape[0]
    spans = {"mesh_vert": (va, nv), "mesh_normal": (na, nn), "mesh_face": (fa, nf),
             "mesh_facenormal": (fa, nf), "mesh_facetexcoord": (fa, nf)}
    if mesh.texcoords is not None:
        spans["mesh_texcoord"] = (ta, nv)
    saved = {k: getattr(model, k)[a:a + n].copy() for k, (a, n) in spans.items()}
    counts = {k: int(getattr(model, k)[i]) for k in _COUNTS}
    try:
        model.mesh_vert[va:va + nv] = mesh.positions
        model.mesh_normal[na:na + nn] = mesh.normals
        model.mesh_face[fa:fa + nf] = mesh.faces
        model.mesh_facenormal[fa:fa + nf] = mesh.face_normals
        model.mesh_facetexcoord[fa:fa + nf] = mesh.faces
        if mesh.texcoords is not None:
            model.mesh_texcoord[ta:ta + nv] = mesh.texcoords
        model.mesh_vertnum[i], model.mesh_normalnum[i], model.mesh_facenum[i] = nv, nn, nf
        if mesh.texcoords is not None:
            model.mesh_texcoordnum[i] = nv
        mujoco.mjr_uploadMesh(model, context, i)
    finally:
        for k, (a, n) in spans.items():
            getattr(model, k)[a:a + n] = saved[k]
        for k, v in counts.items():
            getattr(model, k)[i] = v


def apply_simplified_meshes(model: Any, context: Any, groups: Iterable[int] = (1, 2),
                            spec: Simplification = Simplification(), cache: TensorCache | None = None) -> MeshReport:
    """Give the renderer simplified copies of ``model``'s visual meshes (see the module doc);
    ``context``: the ``mjrContext`` that renders ``model``, made current by the caller."""
    t0 = time.perf_counter()
    cache = mesh_cache(spec) if cache is None else cache
    done, before, after = [], 0, 0
    for i in visual_meshes(model, groups):
        nf = int(model.mesh_facenum[i])
        before += nf
        if nf < MIN_FACES:
            after += nf
            continue
        mesh = simplified_mesh(model, i, spec, cache)
        if mesh.nface == 0 or not fits(model, i, mesh):
            after += nf
            continue
        upload_mesh(model, context, i, mesh)
        done.append(i)
        after += mesh.nface
    return MeshReport(tuple(done), before, after, time.perf_counter() - t0)


def restore_meshes(model: Any, context: Any, meshes: Iterable[int]) -> None:
    """Upload the model's own (full) meshes ``meshes`` again."""
    import mujoco

    for i in meshes:
        mujoco.mjr_uploadMesh(model, context, int(i))


__all__ = ["DEFAULT_ERROR", "LOD_VERSION", "MESHES_VAR", "MESH_MODES", "MeshLodUnavailable", "MeshReport", "RenderMesh", "Simplification",
           "apply_simplified_meshes", "check_meshes", "fits", "mesh_mode", "render_identity", "mesh_cache", "mesh_corners", "restore_meshes",
           "simplified_mesh", "simplify_corners", "upload_mesh", "visual_meshes"]
