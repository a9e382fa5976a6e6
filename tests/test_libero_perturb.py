"""The robustness suite's seven axes on real LIBERO scenes (wamkit.runtime.eval.libero_perturb), and
LIBERO episodes that do not depend on the episodes an env ran before."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from wamkit.runtime.eval.libero_perturb import paraphrase
from wamkit.runtime.eval.perturb import AXES, Perturbation


def test_paraphrases_reword_pick_and_place_and_other_instructions_per_level():
    text = "pick up the alphabet soup and place it in the basket"
    got = [paraphrase(text, lv) for lv in (1, 2, 3)]
    assert got == ["grab the alphabet soup and put it in the basket", "put the alphabet soup into the basket",
                   "the alphabet soup goes in the basket"]
    assert paraphrase("Pick up the black bowl and place it on the plate.", 2) == "set the black bowl onto the plate"
    assert [paraphrase("open the top drawer", lv) for lv in (1, 2, 3)] == [
        "please open the top drawer", "open the top drawer, now", "could you open the top drawer?"]


@pytest.fixture(scope="module")
def L():
    pytest.importorskip("libero.libero")
    from wamkit.runtime.eval import libero

    try:
        libero.find_assets()
    except libero.LiberoUnavailable as exc:
        pytest.skip(str(exc))
    return libero


@contextlib.contextmanager
def _scene(L, lazy: bool = True):
    """LIBERO-Object task 0 at 64 × 64, closed afterwards."""
    env = L.make_libero_env("libero_object", 0, (64, 64), lazy=lazy)
    try:
        yield env
    finally:
        env.close()


def _episode(env, cell: str, seed: int, k: int, actions) -> list[dict]:
    env.perturbation = Perturbation.parse(cell)
    read = lambda o: {key: np.array(v) if key != "task" else v for key, v in o.items()}  # noqa: E731 (before the next step)
    out = [read(env.reset(seed, k))]
    out += [read(env.step(a)[0]) for a in actions]
    return out


def _same(a: list[dict], b: list[dict]) -> bool:
    return all(x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) if k != "task" else x[k] == y[k] for k in x)
               for x, y in zip(a, b))


def test_every_axis_perturbs_a_libero_scene_deterministically_and_is_undone(L):
    """Each axis changes what it names (camera, lighting, background, noise: the frames; robot init: the
    arm; layout: the objects; language: the instruction) and nothing it does not; the same cell and seed
    give the same episode; a clean episode after all of them equals one from a fresh env."""
    rng = np.random.default_rng(0)
    actions = [np.r_[rng.uniform(-1, 1, 6), 1.0].astype(np.float32) for _ in range(3)]  # the gripper closes
    with _scene(L) as fresh:
        clean = _episode(fresh, "clean", 5, 10, actions)
    with _scene(L) as env:
        changes = {}
        for axis in AXES:
            ep = _episode(env, f"{axis}-2", 5, 10, actions)
            assert _same(ep, _episode(env, f"{axis}-2", 5, 10, actions)), axis
            o, c = ep[0], clean[0]
            changes[axis] = {k for k in c if (o[k] != c[k] if k == "task" else not np.array_equal(o[k], c[k]))}
        images = {"observation.images.image", "observation.images.image2"}
        for axis in ("camera", "lighting", "noise"):
            assert changes[axis] == images, (axis, changes[axis])
        assert changes["background"] == {"observation.images.image"}  # the wrist camera sees the table, not the floor
        assert changes["language"] == {"task"}
        assert {"observation.state"} <= changes["robot_init"] and "observation.environment_state" not in changes["robot_init"]
        assert {"observation.environment_state"} <= changes["layout"] and "observation.state" not in changes["layout"]
        assert _same(_episode(env, "clean", 5, 10, actions), clean)  # every edit undone, no state carried over


def test_lazy_frames_equal_eager_ones_under_pixel_noise(L):
    """Noise is drawn per observation whether or not an image is read, so reading a frame later (lazy)
    or at every step (eager) gives the same noisy pixels."""
    actions = [np.zeros(7, np.float32)] * 4
    with _scene(L, lazy=False) as eager:
        want = _episode(eager, "noise-3", 2, 11, actions)
    with _scene(L) as lazy:
        got = _episode(lazy, "noise-3", 2, 11, actions)
    assert _same(want, got)
