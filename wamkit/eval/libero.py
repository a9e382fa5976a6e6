"""LIBERO benchmark support (optional extra: ``pip install -e '.[libero]'``).

What works without the simulator (pure Python + numpy/torch, tested everywhere):

* **Task suites** — :func:`list_suites`, :func:`list_tasks`, :func:`get_task`: the five
  suites ``libero_spatial``, ``libero_object``, ``libero_goal``, ``libero_10``, ``libero_90``,
  in the official task order (task order index 0, the one lerobot and the published
  results use), read from the installed ``hf-libero`` package's files *without importing it*
  (importing ``libero.libero`` writes ``~/.libero/config.yaml`` as a side effect), or from a
  folder the user passes (the package's ``libero/libero`` layout: ``bddl_files/<suite>/``,
  ``init_files/<suite>/`` and, for the official order, ``benchmark/libero_suite_task_map.py``).
* **BDDL** — :func:`read_bddl` / :func:`parse_bddl`: problem, domain, the ``(:language ...)``
  instruction, fixtures, objects, objects of interest and the goal, with LIBERO's
  s-expression grammar (``;`` comments, parenthesised groups).
* **Init states** — :func:`load_init_states`: the official ``<task>.pruned_init`` files, a
  ``torch.save`` zip archive holding a pickled ``numpy.ndarray`` float64 ``[N, 1 + nq + nv]``
  (N = 50; each row is a flattened MuJoCo state ``[time, qpos, qvel]`` as robosuite's
  ``MjSimState.flatten()`` writes it). Loaded with ``weights_only=True`` and only the numpy
  reconstruction globals allowed, so a file cannot run code.
* **Observation / action mapping** — :func:`map_observation`, :func:`map_action`: lerobot's
  LIBERO conventions (``lerobot.envs.libero`` + ``LiberoProcessorStep``), so a policy trained
  on lerobot's LIBERO datasets sees what it saw in training:

  =================================  ====================================================
  wamkit key                         from the robosuite observation
  =================================  ====================================================
  ``observation.images.image``       ``agentview_image`` rotated 180° (``[::-1, ::-1]``)
  ``observation.images.image2``      ``robot0_eye_in_hand_image`` rotated 180°
  ``observation.state`` float32 [8]  ``robot0_eef_pos`` (3) + axis-angle of
                                     ``robot0_eef_quat`` (x, y, z, w) (3) +
                                     ``robot0_gripper_qpos`` (2)
  ``task``                           the task's instruction
  =================================  ====================================================

  Actions are 7-d ``[dx, dy, dz, droll, dpitch, dyaw, gripper]`` for robosuite's OSC_POSE
  controller in delta mode, each in ``[-1, 1]``; gripper ``-1`` opens, ``+1`` closes.

What needs the simulator and LIBERO's scene assets (not on every machine) —
:func:`make_libero_env` returns a :class:`LiberoEnv` with the same small interface as the
Meta-World evaluation env (:class:`wamkit.eval.envs.MetaWorldEnv`):

* ``reset(seed) -> observation`` — restores official init state ``seed % N`` (pass
  ``init_state=i`` to choose it directly; the official protocol runs episode ``i`` from
  init state ``i``), then steps 10 no-op actions so objects settle, as lerobot does;
* ``step(action) -> (observation, success, done)`` — ``success``: LIBERO's goal check after
  the action; ``done``: success, the env ended, or the suite's step budget
  (:data:`MAX_STEPS`) is spent;
* ``instruction`` (the task text) and ``close()``.

The package is imported lazily; a missing package, missing robosuite or missing assets
raise :class:`LiberoUnavailable` saying what to install and where assets are looked for.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

SUITES: tuple[str, ...] = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")
"""The five LIBERO suites (LIBERO-100 = ``libero_10`` + ``libero_90``)."""

MAX_STEPS: dict[str, int] = {
    "libero_spatial": 280,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}
"""Per-suite episode budgets (lerobot's, a margin over the longest training demo)."""

CAMERAS: dict[str, str] = {"agentview_image": "image", "robot0_eye_in_hand_image": "image2"}
"""robosuite observation key -> wamkit camera key (lerobot's ``camera_name_mapping``)."""

STATE_DIM = 8
ACTION_DIM = 7
NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)
"""Do nothing with the gripper open (used to let the scene settle after a reset)."""
SETTLE_STEPS = 10

ASSET_SUBDIRS = ("articulated_objects", "stable_scanned_objects", "turbosquid_objects",
                 "stable_hope_objects", "scenes")
"""Folders LIBERO's asset loader needs (``libero.libero.utils.download_utils``)."""

INSTALL_HINT = ("pip install -e '.[libero]'  (hf-libero 0.1.6 with robosuite 1.4.0; Linux, "
                "mujoco 3.3.0 as pinned for Meta-World)")


class LiberoError(RuntimeError):
    """A LIBERO file that is missing or not in the official format."""


class LiberoUnavailable(LiberoError):
    """The LIBERO package, robosuite or LIBERO's scene assets are not installed."""


# --------------------------------------------------------------------------- locations


def _package_root() -> Path | None:
    """``.../site-packages/libero/libero`` of the installed package, without importing it."""
    try:
        spec = importlib.util.find_spec("libero")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for loc in spec.submodule_search_locations:
        root = Path(loc) / "libero"
        if (root / "bddl_files").is_dir():
            return root
    return None


def _config_paths() -> dict[str, str]:
    """The paths in LIBERO's own config (``$LIBERO_CONFIG_PATH`` or ``~/.libero``), if any."""
    cfg = Path(os.environ.get("LIBERO_CONFIG_PATH", os.path.expanduser("~/.libero"))) / "config.yaml"
    if not cfg.is_file():
        return {}
    try:
        import yaml

        data = yaml.safe_load(cfg.read_text()) or {}
    except Exception:
        return {}
    return {k: str(v) for k, v in data.items() if isinstance(v, str)} if isinstance(data, dict) else {}


@dataclass(frozen=True)
class LiberoFiles:
    """Where a LIBERO tree keeps its task and init-state files."""

    bddl_dir: Path
    init_dir: Path
    task_map: Path | None
    """``benchmark/libero_suite_task_map.py`` (official task order), or None."""


def libero_files(root: str | os.PathLike[str] | None = None) -> LiberoFiles:
    """Locate the task files: ``root`` if given (a ``libero/libero``-style folder), else the
    paths in LIBERO's config file, else the installed package's own files."""
    if root is not None:
        r = Path(root).expanduser()
        if not (r / "bddl_files").is_dir():
            raise LiberoError(f"{r} has no bddl_files/ folder; expected the layout of the hf-libero "
                              f"package's libero/libero: bddl_files/<suite>/*.bddl, "
                              f"init_files/<suite>/*.pruned_init")
        tm = r / "benchmark" / "libero_suite_task_map.py"
        return LiberoFiles(r / "bddl_files", r / "init_files", tm if tm.is_file() else None)
    pkg = _package_root()
    cfg = _config_paths()
    if pkg is None and "bddl_files" not in cfg:
        raise LiberoUnavailable(f"LIBERO's task files were not found: the 'libero' package is not "
                                f"installed. Install it with {INSTALL_HINT}, or pass root= a folder "
                                f"with bddl_files/ and init_files/.")
    base = pkg if pkg is not None else Path(cfg["bddl_files"]).parent
    bddl = Path(cfg["bddl_files"]) if "bddl_files" in cfg and Path(cfg["bddl_files"]).is_dir() else base / "bddl_files"
    init = Path(cfg["init_states"]) if "init_states" in cfg and Path(cfg["init_states"]).is_dir() else base / "init_files"
    tm = (pkg or base) / "benchmark" / "libero_suite_task_map.py"
    return LiberoFiles(bddl, init, tm if tm.is_file() else None)


# --------------------------------------------------------------------------- BDDL


def _tokenize(text: str) -> list[Any]:
    """BDDL s-expression -> nested lists of str (bddl.parsing.scan_tokens, case kept)."""
    text = re.sub(r";.*$", "", text, flags=re.MULTILINE)
    stack: list[list[Any]] = []
    tokens: list[Any] = []
    for t in re.findall(r"[()]|[^\s()]+", text):
        if t == "(":
            stack.append(tokens)
            tokens = []
        elif t == ")":
            if not stack:
                raise ValueError("unbalanced ')'")
            group, tokens = tokens, stack.pop()
            tokens.append(group)
        else:
            tokens.append(t)
    if stack:
        raise ValueError("missing ')'")
    if len(tokens) != 1 or not isinstance(tokens[0], list):
        raise ValueError("expected one (define ...) expression")
    return tokens[0]


def _typed_names(group: list[Any]) -> dict[str, str]:
    """``a b - category c - other`` -> {a: category, b: category, c: other}."""
    out: dict[str, str] = {}
    pending: list[str] = []
    items = [t for t in group if isinstance(t, str)]
    i = 0
    while i < len(items):
        if items[i] == "-" and i + 1 < len(items):
            for n in pending:
                out[n] = items[i + 1]
            pending = []
            i += 2
        else:
            pending.append(items[i])
            i += 1
    for n in pending:
        out[n] = "object"
    return out


@dataclass(frozen=True)
class BDDLProblem:
    """The parts of a LIBERO BDDL problem an evaluation needs."""

    problem: str
    domain: str
    language: str
    """The ``(:language ...)`` text, whitespace normalised, case kept (LIBERO's env lowercases it)."""
    fixtures: dict[str, str] = field(default_factory=dict)
    objects: dict[str, str] = field(default_factory=dict)
    obj_of_interest: tuple[str, ...] = ()
    goal: list[Any] = field(default_factory=list)
    """The ``(:goal ...)`` body as nested token lists, e.g. ``['And', ['Open', 'x'], ...]``."""


def parse_bddl(text: str, source: str = "<string>") -> BDDLProblem:
    """Parse a LIBERO BDDL problem; ``source`` names the file in errors."""
    try:
        tree = _tokenize(text)
    except ValueError as e:
        raise LiberoError(f"{source}: not a BDDL problem ({e})") from None
    if not tree or tree[0] != "define":
        raise LiberoError(f"{source}: not a BDDL problem (expected '(define (problem ...) ...)')")
    problem = domain = ""
    language: str | None = None
    fixtures: dict[str, str] = {}
    objects: dict[str, str] = {}
    interest: tuple[str, ...] = ()
    goal: list[Any] = []
    for group in tree[1:]:
        if not isinstance(group, list) or not group:
            continue
        head = group[0]
        if head == "problem" and len(group) > 1:
            problem = str(group[-1])
        elif head == ":domain" and len(group) > 1:
            domain = str(group[1])
        elif head == ":language":
            language = " ".join(t for t in group[1:] if isinstance(t, str))
        elif head == ":fixtures":
            fixtures = _typed_names(group[1:])
        elif head == ":objects":
            objects = _typed_names(group[1:])
        elif head == ":obj_of_interest":
            interest = tuple(t for t in group[1:] if isinstance(t, str))
        elif head == ":goal":
            goal = group[1] if len(group) == 2 and isinstance(group[1], list) else group[1:]
    if language is None:
        raise LiberoError(f"{source}: no (:language ...) instruction in the BDDL problem")
    return BDDLProblem(problem, domain, language, fixtures, objects, interest, goal)


def read_bddl(path: str | os.PathLike[str]) -> BDDLProblem:
    p = Path(path)
    if not p.is_file():
        raise LiberoError(f"BDDL file not found: {p}")
    return parse_bddl(p.read_text(encoding="utf-8"), source=str(p))


# --------------------------------------------------------------------------- suites and tasks


def instruction_from_name(name: str) -> str:
    """The benchmark's instruction for a task file name (``libero.libero.benchmark``'s
    ``grab_language_from_filename``): drop a ``<SCENE>_`` prefix, underscores -> spaces.

    This, not the BDDL ``(:language)`` text, is what lerobot's LIBERO env passes as the task
    and what lerobot's LIBERO datasets carry (they differ for 34 of the 130 tasks, e.g.
    "pick up the black bowl ..." vs. "Pick the akita black bowl ...").
    """
    name = name[:-5] if name.endswith(".bddl") else name
    if name[:1].isupper():
        m = re.search(r"SCENE\d+_", name)
        if m:
            name = name[m.end():]
    return " ".join(name.split("_"))


@dataclass(frozen=True)
class LiberoTask:
    suite: str
    task_id: int
    name: str
    instruction: str
    """Benchmark instruction (from the name; lerobot's task text)."""
    bddl_path: Path
    init_states_path: Path

    def bddl(self) -> BDDLProblem:
        return read_bddl(self.bddl_path)

    @property
    def language(self) -> str:
        """The BDDL ``(:language ...)`` text."""
        return self.bddl().language

    def init_states(self, **kw: Any) -> np.ndarray:
        return load_init_states(self.init_states_path, **kw)


def _check_suite(suite: str) -> None:
    if suite not in SUITES:
        raise LiberoError(f"unknown LIBERO suite {suite!r}; expected one of {', '.join(SUITES)}")


def _official_order(files: LiberoFiles, suite: str) -> list[str] | None:
    if files.task_map is None:
        return None
    try:
        module = ast.parse(files.task_map.read_text(encoding="utf-8"))
        for node in module.body:
            if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "libero_task_map"
                                                    for t in node.targets):
                mapping = ast.literal_eval(node.value)
                names = mapping.get(suite)
                return [str(n) for n in names] if names is not None else None
    except (SyntaxError, ValueError, OSError):
        return None
    return None


def list_suites(root: str | os.PathLike[str] | None = None) -> list[str]:
    """The suites present under the task files (subset of :data:`SUITES`, in that order)."""
    files = libero_files(root)
    return [s for s in SUITES if (files.bddl_dir / s).is_dir()]


def list_tasks(suite: str, root: str | os.PathLike[str] | None = None) -> list[LiberoTask]:
    """A suite's tasks, ``task_id`` in the official order (``libero_suite_task_map``; a folder
    without it falls back to sorted BDDL file names, which is *not* the official order)."""
    _check_suite(suite)
    files = libero_files(root)
    folder = files.bddl_dir / suite
    if not folder.is_dir():
        raise LiberoError(f"suite {suite!r} has no task folder {folder}")
    names = _official_order(files, suite)
    if names is None:
        names = sorted(p.stem for p in folder.glob("*.bddl"))
    if not names:
        raise LiberoError(f"suite {suite!r}: no .bddl files in {folder}")
    return [LiberoTask(suite, i, n, instruction_from_name(n), folder / f"{n}.bddl",
                       files.init_dir / suite / f"{n}.pruned_init") for i, n in enumerate(names)]


def get_task(suite: str, task_id: int, root: str | os.PathLike[str] | None = None) -> LiberoTask:
    tasks = list_tasks(suite, root)
    if not 0 <= int(task_id) < len(tasks):
        raise LiberoError(f"task_id {task_id} out of range for {suite} (0..{len(tasks) - 1})")
    return tasks[int(task_id)]


# --------------------------------------------------------------------------- init states


def _numpy_safe_globals() -> list[Any]:
    """What unpickling a numpy array needs — ``numpy.core`` names too (files saved with numpy 1)."""
    try:
        from numpy._core.multiarray import _reconstruct
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef]
    allowed: list[Any] = [_reconstruct, (_reconstruct, "numpy.core.multiarray._reconstruct"),
                          np.ndarray, np.dtype]
    for t in (np.float64, np.float32, np.int64, np.int32):
        allowed.append(type(np.dtype(t)))
    return allowed


def load_init_states(path: str | os.PathLike[str], state_dim: int | None = None,
                     trusted: bool = False) -> np.ndarray:
    """Load an official LIBERO init-state file as float64 ``[N, 1 + nq + nv]``.

    The file is a ``torch.save`` archive of a numpy array (as the package's
    ``Benchmark.get_task_init_states`` reads it). ``state_dim``: the flattened MuJoCo state
    size of the task's scene, checked when given. ``trusted=True`` allows arbitrary pickles
    (``weights_only=False``) for files in another, non-official layout.
    """
    import pickle

    import torch

    p = Path(path)
    expected = f"float array [N, 1 + nq + nv]{'' if state_dim is None else f' = [N, {state_dim}]'}"
    if not p.is_file():
        raise LiberoError(f"init-state file not found: {p} (expected a torch.save'd {expected}, "
                          f"N = 50 for the official .pruned_init files)")
    try:
        if trusted:
            data = torch.load(p, weights_only=False, map_location="cpu")  # nosec B614
        else:
            with torch.serialization.safe_globals(_numpy_safe_globals()):
                data = torch.load(p, weights_only=True, map_location="cpu")
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise LiberoError(f"{p}: not a LIBERO init-state file (expected a torch.save'd numpy "
                          f"{expected}): {first}") from None
    if isinstance(data, torch.Tensor):
        data = data.detach().cpu().numpy()
    if not isinstance(data, np.ndarray):
        raise LiberoError(f"{p}: holds a {type(data).__name__}, expected a numpy {expected}")
    if data.ndim == 1:
        data = data.reshape(1, -1)
    if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] < 2:
        raise LiberoError(f"{p}: init states have shape {tuple(data.shape)}, expected {expected}")
    if not np.issubdtype(data.dtype, np.floating):
        raise LiberoError(f"{p}: init states are {data.dtype}, expected a float {expected}")
    if state_dim is not None and data.shape[1] != state_dim:
        raise LiberoError(f"{p}: init states have shape {tuple(data.shape)}, expected {expected} "
                          f"(this scene's MuJoCo state); the file belongs to another task or "
                          f"LIBERO version")
    if not np.all(np.isfinite(data)):
        raise LiberoError(f"{p}: init states contain NaN or inf")
    return np.ascontiguousarray(data, dtype=np.float64)


# --------------------------------------------------------------------------- observations, actions


def quat2axisangle(quat: np.ndarray) -> np.ndarray:
    """Axis-angle ``[3]`` of a quaternion ``(x, y, z, w)`` (robosuite's convention), computed in
    float32 like lerobot's ``LiberoProcessorStep``."""
    q = np.asarray(quat, dtype=np.float32).reshape(-1)
    if q.shape != (4,):
        raise LiberoError(f"robot0_eef_quat has shape {np.shape(quat)}, expected (4,) (x, y, z, w)")
    w = np.clip(q[3], np.float32(-1.0), np.float32(1.0))
    den = np.sqrt(np.maximum(np.float32(1.0) - w * w, np.float32(0.0)))
    if den <= 1e-10:
        return np.zeros(3, dtype=np.float32)
    angle = np.float32(2.0) * np.arccos(w)
    return (q[:3] / den * angle).astype(np.float32)


def _vector(raw: Mapping[str, Any], key: str, n: int) -> np.ndarray:
    if key not in raw:
        raise LiberoError(f"raw LIBERO observation has no {key!r} (keys: {', '.join(sorted(raw))})")
    v = np.asarray(raw[key], dtype=np.float32).reshape(-1)
    if v.shape != (n,):
        raise LiberoError(f"{key} has shape {np.shape(raw[key])}, expected ({n},)")
    return v


def libero_state(raw: Mapping[str, Any]) -> np.ndarray:
    """float32 [8]: eef position (3), eef axis-angle (3), gripper finger qpos (2)."""
    pos = _vector(raw, "robot0_eef_pos", 3)
    quat = _vector(raw, "robot0_eef_quat", 4)
    grip = _vector(raw, "robot0_gripper_qpos", 2)
    return np.concatenate([pos, quat2axisangle(quat), grip]).astype(np.float32)


def map_observation(raw: Mapping[str, Any], task: str,
                    cameras: Mapping[str, str] | None = None) -> dict[str, Any]:
    """A robosuite/LIBERO observation dict -> wamkit's layout (:mod:`wamkit.eval.protocol`).

    Images are rotated 180° (LIBERO renders them upside down; lerobot's datasets store them
    rotated) and copied, uint8 ``[H, W, 3]``. ``cameras``: robosuite key -> wamkit camera key
    (default :data:`CAMERAS`).
    """
    out: dict[str, Any] = {}
    for src, dst in (CAMERAS if cameras is None else cameras).items():
        if src not in raw:
            raise LiberoError(f"raw LIBERO observation has no camera {src!r} "
                              f"(keys: {', '.join(sorted(raw))})")
        img = np.asarray(raw[src])
        if img.ndim != 3 or img.shape[2] != 3:
            raise LiberoError(f"{src} has shape {img.shape}, expected [H, W, 3]")
        if img.dtype != np.uint8:
            raise LiberoError(f"{src} is {img.dtype}, expected uint8")
        out[f"observation.images.{dst}"] = np.ascontiguousarray(img[::-1, ::-1])
    out["observation.state"] = libero_state(raw)
    out["task"] = str(task)
    return out


def map_action(action: Any) -> np.ndarray:
    """A policy action (dataset units) -> the float64 [7] robosuite's OSC_POSE controller takes,
    clipped to its ``[-1, 1]`` range. lerobot's LIBERO datasets store this action unchanged."""
    a = np.asarray(action, dtype=np.float64)
    if a.ndim == 2 and a.shape[0] == 1:
        a = a[0]
    if a.shape != (ACTION_DIM,):
        raise LiberoError(f"LIBERO action has shape {np.shape(action)}, expected ({ACTION_DIM},): "
                          f"[dx, dy, dz, droll, dpitch, dyaw, gripper]")
    if not np.all(np.isfinite(a)):
        raise LiberoError(f"LIBERO action is not finite: {a}")
    return np.clip(a, -1.0, 1.0)


# --------------------------------------------------------------------------- environment


def asset_locations(assets_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """Where LIBERO's scene assets are looked for, in order: ``assets_dir``,
    ``$WAMKIT_LIBERO_ASSETS``, the package's ``libero/libero/assets``, ``~/.cache/libero/assets``
    (the last two are where ``libero.libero.get_assets_path`` looks)."""
    locs: list[Path] = []
    if assets_dir is not None:
        locs.append(Path(assets_dir).expanduser())
    if os.environ.get("WAMKIT_LIBERO_ASSETS"):
        locs.append(Path(os.environ["WAMKIT_LIBERO_ASSETS"]).expanduser())
    pkg = _package_root()
    if pkg is not None:
        locs.append(pkg / "assets")
    locs.append(Path(os.path.expanduser("~")) / ".cache" / "libero" / "assets")
    return locs


def find_assets(assets_dir: str | os.PathLike[str] | None = None) -> Path:
    """The first asset folder that has all of :data:`ASSET_SUBDIRS`, else :class:`LiberoUnavailable`."""
    locs = asset_locations(assets_dir)
    for loc in locs:
        if all((loc / s).is_dir() for s in ASSET_SUBDIRS):
            return loc
    looked = "\n".join(f"  {p}" for p in locs)
    raise LiberoUnavailable(
        f"LIBERO's scene assets were not found. Looked in:\n{looked}\nEach needs the folders "
        f"{', '.join(ASSET_SUBDIRS)} (the 'lerobot/libero-assets' data set, or the assets/ "
        f"folder of a LIBERO checkout). Copy them to one of these places, or pass assets_dir= "
        f"(or set WAMKIT_LIBERO_ASSETS).")


def _import_libero() -> Any:
    missing = [m for m in ("libero", "robosuite", "bddl") if importlib.util.find_spec(m) is None]
    if missing or _package_root() is None:
        raise LiberoUnavailable(f"the LIBERO simulator is not installed (missing: "
                                f"{', '.join(missing) or 'libero.libero'}). Install it with "
                                f"{INSTALL_HINT}; it also needs LIBERO's scene assets (see "
                                f"find_assets).")
    import libero.libero as ll

    return ll


class LiberoEnv:
    """One LIBERO task, observations and actions in wamkit's layout (see the module doc)."""

    episode_indexed = True
    """The harness passes the episode index as ``init_state`` (the official protocol: episode k
    starts from init state k)."""

    def __init__(self, task: LiberoTask, sim: Any, init_states: np.ndarray | None,
                 max_steps: int, cameras: Mapping[str, str] | None = None,
                 settle_steps: int = SETTLE_STEPS) -> None:
        self.task = task
        self.sim = sim
        self.init_states = init_states
        self.max_steps = int(max_steps)
        self.cameras = dict(CAMERAS if cameras is None else cameras)
        self.settle_steps = int(settle_steps)
        self.instruction = task.instruction
        self._t = 0

    def _observation(self, raw: Mapping[str, Any]) -> dict[str, Any]:
        return map_observation(raw, self.instruction, self.cameras)

    def reset(self, seed: int, init_state: int | None = None) -> dict[str, Any]:
        self.sim.seed(int(seed))
        raw = self.sim.reset()
        if self.init_states is not None:
            i = (int(seed) if init_state is None else int(init_state)) % len(self.init_states)
            raw = self.sim.set_init_state(self.init_states[i])
        for _ in range(self.settle_steps):
            raw, _, _, _ = self.sim.step(NOOP_ACTION.copy())
        self._t = 0
        return self._observation(raw)

    def step(self, action: Any) -> tuple[dict[str, Any], bool, bool]:
        raw, _reward, done, _info = self.sim.step(map_action(action))
        self._t += 1
        success = bool(self.sim.check_success())
        return self._observation(raw), success, bool(done) or success or self._t >= self.max_steps

    def close(self) -> None:
        if self.sim is not None:
            try:
                self.sim.close()
            finally:
                self.sim = None


def make_libero_env(suite: str, task_id: int, image_size: Sequence[int] = (256, 256),
                    root: str | os.PathLike[str] | None = None,
                    assets_dir: str | os.PathLike[str] | None = None,
                    init_states: bool = True, max_steps: int | None = None,
                    cameras: Mapping[str, str] | None = None, control_freq: int = 20,
                    **sim_kwargs: Any) -> LiberoEnv:
    """Build a :class:`LiberoEnv` for ``suite``'s task ``task_id`` (official order).

    ``image_size``: (H, W) of both cameras (lerobot's LIBERO datasets: 256 x 256).
    ``root``: a folder with the task files (default: the installed package's).
    ``assets_dir``: LIBERO's scene assets (see :func:`find_assets`). ``init_states=False``
    starts from LIBERO's own random placement instead of the official init states. Extra
    keyword arguments go to ``libero.libero.envs.OffScreenRenderEnv``.
    """
    _check_suite(suite)
    ll = _import_libero()
    assets = find_assets(assets_dir)
    task = get_task(suite, task_id, root)
    if not task.bddl_path.is_file():
        raise LiberoError(f"BDDL file not found: {task.bddl_path}")
    states = load_init_states(task.init_states_path) if init_states else None
    # Point LIBERO's asset lookup at the folder found, so it never tries to download.
    ll._assets_path_cache = str(assets)
    from libero.libero.envs import OffScreenRenderEnv

    h, w = (int(image_size[0]), int(image_size[1]))
    sim = OffScreenRenderEnv(bddl_file_name=str(task.bddl_path), camera_heights=h, camera_widths=w,
                             control_freq=control_freq, **sim_kwargs)
    if states is not None:
        dim = int(sim.get_sim_state().shape[0])
        if states.shape[1] != dim:
            sim.close()
            raise LiberoError(f"{task.init_states_path}: init states have shape {states.shape}, "
                              f"expected [N, {dim}] (this scene's MuJoCo state)")
    return LiberoEnv(task, sim, states,
                     MAX_STEPS.get(suite, 500) if max_steps is None else max_steps, cameras)


__all__ = [
    "ACTION_DIM", "ASSET_SUBDIRS", "BDDLProblem", "CAMERAS", "LiberoEnv", "LiberoError",
    "LiberoFiles", "LiberoTask", "LiberoUnavailable", "MAX_STEPS", "NOOP_ACTION", "STATE_DIM",
    "SUITES", "asset_locations", "find_assets", "get_task", "instruction_from_name",
    "libero_files", "libero_state", "list_suites", "list_tasks", "load_init_states",
    "make_libero_env", "map_action", "map_observation", "parse_bddl", "quat2axisangle",
    "read_bddl",
]
