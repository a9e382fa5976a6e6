"""Simplified visual meshes for LIBERO's renderer (wamkit.runtime.eval.libero_lod): the simplifier on a
mesh whose surface is known, the renderer's copy on a real MuJoCo model, and real LIBERO scenes."""

from __future__ import annotations

import numpy as np
import pytest

from wamkit.runtime.eval import libero_lod as lod

pytest.importorskip("meshoptimizer")


def _sphere_soup(n_lat: int = 48, n_lon: int = 96, r: float = 0.05):
    """A UV sphere as a triangle soup (3 corners a face, flat normals, texture coordinates with a seam
    at longitude 0): positions / normals [3F, 3], texcoords [3F, 2]."""
    th = np.linspace(0, np.pi, n_lat + 1)
    ph = np.linspace(0, 2 * np.pi, n_lon + 1)
    T, P = np.meshgrid(th, ph, indexing="ij")
    xyz = r * np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    uv = np.stack([P / (2 * np.pi), T / np.pi], -1)
    xyz[:, -1] = xyz[:, 0]  # the seam: the same positions, other texture coordinates
    idx = np.arange((n_lat + 1) * (n_lon + 1)).reshape(n_lat + 1, n_lon + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    p, t = xyz.reshape(-1, 3)[tri], uv.reshape(-1, 2)[tri]
    area = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    keep = np.linalg.norm(area, axis=-1) > 1e-12  # the poles' degenerate triangles
    p, t, area = p[keep], t[keep], area[keep]
    n = np.repeat(area / np.linalg.norm(area, axis=-1, keepdims=True), 3, axis=0)
    return p.reshape(-1, 3).astype(np.float32), n.astype(np.float32), t.reshape(-1, 2).astype(np.float32)


def test_welding_alone_gives_back_every_triangle_corner():
    pos, nrm, tex = _sphere_soup()
    mesh = lod.simplify_corners(pos, nrm, tex, lod.Simplification(error=0.0))
    assert mesh.nface == pos.shape[0] // 3
    assert mesh.positions.shape[0] < pos.shape[0] / 5  # welded: a vertex per (position, uv), not per corner
    np.testing.assert_array_equal(mesh.positions[mesh.faces].reshape(-1, 3), pos)
    np.testing.assert_array_equal(mesh.texcoords[mesh.faces].reshape(-1, 2), tex)
    np.testing.assert_array_equal(mesh.normals[mesh.face_normals].reshape(-1, 3), nrm)


def test_a_simplified_mesh_keeps_original_vertices_on_the_surface_and_its_texture_seam():
    pos, nrm, tex = _sphere_soup()
    r = 0.05
    mesh = lod.simplify_corners(pos, nrm, tex, lod.Simplification(error=0.01, max_faces=0))
    assert 0 < mesh.nface < pos.shape[0] // 3 / 4
    corners = {tuple(row) for row in np.hstack([pos, tex]).round(6)}
    kept = np.hstack([mesh.positions, mesh.texcoords]).round(6)
    assert all(tuple(row) in corners for row in kept)  # each vertex an original (position, uv) pair
    # the faces stay near the surface: a face's centre is at most a few % of r inside the sphere
    centre = mesh.positions[mesh.faces].mean(1)
    assert np.linalg.norm(centre, axis=-1).min() > 0.9 * r
    # no face spans the texture seam (u jumping from ~1 back to ~0)
    u = mesh.texcoords[mesh.faces][..., 0]
    assert (u.max(1) - u.min(1)).max() < 0.5
    # corner normals: unit length, and facing out
    n = mesh.normals[mesh.face_normals]
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1, atol=1e-5)
    assert ((n * centre[:, None, :]).sum(-1) > 0).all()


def test_the_face_budget_applies_while_the_error_stays_under_its_bound():
    pos, nrm, tex = _sphere_soup()
    fine = lod.simplify_corners(pos, nrm, tex, lod.Simplification(error=0.002, max_faces=0))
    capped = lod.simplify_corners(pos, nrm, tex, lod.Simplification(error=0.002, max_faces=300, max_error=0.2))
    bounded = lod.simplify_corners(pos, nrm, tex, lod.Simplification(error=0.002, max_faces=300, max_error=0.002))
    assert capped.nface <= 300 < fine.nface
    assert bounded.nface == fine.nface  # the bound stops it first


def test_meshes_mode_comes_from_the_argument_or_the_variable_and_is_checked(monkeypatch):
    monkeypatch.delenv(lod.MESHES_VAR, raising=False)
    assert lod.mesh_mode() == "simplified"
    monkeypatch.setenv(lod.MESHES_VAR, "full")
    assert lod.mesh_mode() == "full" and lod.render_identity() == {}
    assert lod.mesh_mode("simplified") == "simplified"
    assert lod.render_identity("simplified")["lod"]["version"] == lod.LOD_VERSION
    monkeypatch.setenv(lod.MESHES_VAR, "low")
    with pytest.raises(ValueError, match=r"WAMKIT_LIBERO_MESHES='low': allowed simplified, full"):
        lod.mesh_mode()
    with pytest.raises(ValueError, match="allowed simplified, full"):
        lod.mesh_mode("half")


def _xml(pos, nrm, tex, faces) -> str:
    """A MuJoCo scene: the mesh as a visual geom (group 1, colliding with nothing) beside a
    colliding box, lit, seen by a fixed camera."""
    f = " ".join(map(str, faces.ravel()))
    return f"""<mujoco><asset>
  <texture name="grid" type="2d" builtin="checker" width="64" height="64" rgb1="1 0.2 0.1" rgb2="0.1 0.3 1"/>
  <material name="m" texture="grid"/>
  <mesh name="ball" vertex="{' '.join(map(str, pos.ravel()))}" normal="{' '.join(map(str, nrm.ravel()))}"
        texcoord="{' '.join(map(str, tex.ravel()))}" face="{f}"/>
</asset><worldbody>
  <light pos="0 0 1"/>
  <camera name="cam" pos="0 -0.25 0.05" xyaxes="1 0 0 0 0.2 1"/>
  <body name="b"><geom type="mesh" mesh="ball" material="m" group="1" contype="0" conaffinity="0"/></body>
  <geom type="box" size="0.2 0.2 0.01" pos="0 0 -0.08"/>
</worldbody></mujoco>"""


def test_the_renderer_draws_the_simplified_copy_and_the_model_stays_as_it_was():
    mujoco = pytest.importorskip("mujoco")
    pos, nrm, tex = _sphere_soup(24, 48)
    faces = np.arange(pos.shape[0]).reshape(-1, 3)
    model = mujoco.MjModel.from_xml_string(_xml(pos, nrm, tex, faces))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    before = {k: getattr(model, k).copy() for k in lod._ARRAYS + lod._COUNTS + ("mesh_graph",)}
    with mujoco.Renderer(model, 96, 96) as r:
        def frame():
            r.update_scene(data, "cam")
            return r.render().astype(np.int16)
        full = frame()
        assert lod.visual_meshes(model, (1,)) == [0] and lod.visual_meshes(model, (0,)) == []
        same = lod.apply_simplified_meshes(model, r._mjr_context, (1,), lod.Simplification(error=0.0), cache=None)
        assert same.meshes == (0,) and same.faces_after == same.faces_before
        np.testing.assert_array_equal(frame(), full)  # the mechanism alone changes no pixel
        less = lod.apply_simplified_meshes(model, r._mjr_context, (1,), lod.Simplification(error=0.01), cache=None)
        assert less.faces_after < less.faces_before / 4
        simplified = frame()
        assert 0 < np.abs(simplified - full).mean() < 2.0, np.abs(simplified - full).mean()
        lod.restore_meshes(model, r._mjr_context, less.meshes)
        np.testing.assert_array_equal(frame(), full)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(model, k), v, err_msg=k)


def test_simplified_meshes_are_cached_by_the_mesh_content_and_the_settings(tmp_path):
    mujoco = pytest.importorskip("mujoco")
    pos, nrm, tex = _sphere_soup(24, 48)
    model = mujoco.MjModel.from_xml_string(_xml(pos, nrm, tex, np.arange(pos.shape[0]).reshape(-1, 3)))
    spec = lod.Simplification(error=0.01)
    first = lod.mesh_cache(spec, tmp_path)
    a = lod.simplified_mesh(model, 0, spec, first)
    again = lod.mesh_cache(spec, tmp_path)
    b = lod.simplified_mesh(model, 0, spec, again)
    assert (first.misses, again.hits, again.misses) == (1, 1, 0)
    np.testing.assert_array_equal(a.faces, b.faces)
    other = lod.mesh_cache(lod.Simplification(error=0.02), tmp_path)
    c = lod.simplified_mesh(model, 0, lod.Simplification(error=0.02), other)
    assert other.misses == 1 and c.nface < a.nface


def test_a_real_libero_scene_renders_simplified_meshes_near_the_full_ones_with_the_same_physics(tmp_path,
                                                                                             monkeypatch):
    """LIBERO-Object scenes with simplified and with full visual meshes: the same states after the same
    actions (the MjModel is untouched), frames a mean of under 4 grey levels apart, ≥ 4× fewer faces."""
    pytest.importorskip("libero.libero")
    from wamkit.runtime.eval import libero as L

    try:
        L.find_assets()
    except L.LiberoUnavailable as exc:
        pytest.skip(str(exc))
    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path))
    rng = np.random.default_rng(0)
    actions = [np.r_[rng.uniform(-1, 1, 6), -1.0].astype(np.float32) for _ in range(6)]
    for task, init in ((0, 3), (5, 0)):
        envs = {m: L.make_libero_env("libero_object", task, (128, 128), lazy=True, meshes=m) for m in ("full", "simplified")}
        try:
            full, simp = envs["full"], envs["simplified"]
            assert full.mesh_report is None
            rep = simp.mesh_report
            assert rep.faces_after * 4 < rep.faces_before, rep
            a, b = full.reset(0, init), simp.reset(0, init)
            for t in range(len(actions) + 1):
                np.testing.assert_array_equal(a["observation.state"], b["observation.state"])
                np.testing.assert_array_equal(a["observation.environment_state"], b["observation.environment_state"])
                for cam in ("image", "image2"):
                    x = a[f"observation.images.{cam}"].astype(np.int16)
                    y = b[f"observation.images.{cam}"].astype(np.int16)
                    assert np.abs(x - y).mean() < 4.0, (task, t, cam, np.abs(x - y).mean())
                if t < len(actions):
                    a, b = full.step(actions[t])[0], simp.step(actions[t])[0]
            m0, m1 = full.sim.env.sim.model._model, simp.sim.env.sim.model._model
            for k in lod._ARRAYS + lod._COUNTS:
                np.testing.assert_array_equal(getattr(m0, k), getattr(m1, k), err_msg=k)
        finally:
            for e in envs.values():
                e.close()
    assert any((tmp_path / "libero" / "meshes").rglob("*.safetensors"))  # simplified once, kept for the next build


def test_an_eval_worker_that_would_render_other_frames_than_the_evaluation_records_refuses(monkeypatch):
    """The evaluation records the frames' settings from the process that starts it; a worker (a
    forkserver keeps the environment it started with) whose simulator would render others refuses
    before building a scene, instead of writing episodes the manifest misdescribes."""
    from wamkit.runtime.eval.harness import _Runner
    from wamkit.runtime.eval.spec import EvalError, EvalSpec, PolicySpec

    monkeypatch.setenv(lod.MESHES_VAR, "simplified")
    spec = EvalSpec(env="libero", tasks=("libero_object/0",), frames=lod.render_identity())
    assert spec.key()["render"]["meshes"] == "simplified"
    monkeypatch.setenv(lod.MESHES_VAR, "full")
    runner = _Runner(PolicySpec("expert"), spec)
    with pytest.raises(EvalError, match="this process renders the defaults, the evaluation records"):
        runner.env("libero_object/0", "clean", (64, 64), ())
    assert "render" not in EvalSpec(env="libero").key()  # full meshes: the manifest of before simplification
