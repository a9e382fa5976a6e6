"""lerobot's own async-inference policy server serves an exported wamkit policy: a loopback gRPC
test sends lerobot's client-side messages (policy instructions, a raw observation in chunks),
gets an action chunk back and checks it equals local inference (``wamkit.load_policy``)."""

import pickle
import time

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim


@pytest.fixture
def server():
    from lerobot_policy_wamkit.serve import local_server

    with local_server(fps=20, inference_latency=0.0, obs_queue_timeout=30) as stub:
        yield stub


@pytest.fixture(scope="module")
def wide(run, tmp_path_factory):
    """The conftest run exported for cameras that deliver 48x64 (it was trained at 32x32)."""
    from lerobot_policy_wamkit.export import export

    return export(run, tmp_path_factory.mktemp("wide") / "policy", cameras=(48, 64))


def test_policy_server_serves_the_same_actions_as_local_inference(server, wide):
    """Raw 48x64 camera images: the server's own resize is a no-op at the declared size and the
    policy fits them to 32x32 as training did, so served and local actions agree bit for bit."""
    import wamkit
    from lerobot.async_inference.helpers import RemotePolicyConfig, TimedObservation
    from lerobot.transport import services_pb2
    from lerobot.transport.utils import send_bytes_in_chunks

    from lerobot_policy_wamkit.serve import robot_features

    folder = wide
    features = robot_features(folder)
    assert set(features) == {"observation.state", "observation.images.corner", "observation.images.gripper"}
    assert tuple(features["observation.images.corner"]["shape"]) == (48, 64, 3)
    server.Ready(services_pb2.Empty())
    setup = RemotePolicyConfig(policy_type="wamkit", pretrained_name_or_path=str(folder), lerobot_features=features,
                               actions_per_chunk=6, device="cpu")
    server.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(setup)))

    rng = np.random.default_rng(4)
    cams = {c: rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for c in ("corner", "gripper")}
    state = rng.normal(size=4).astype(np.float32)
    raw = {**cams, **{f"state_{i}": float(v) for i, v in enumerate(state)}, "task": "push the puck to the goal"}
    obs = TimedObservation(timestamp=time.time(), timestep=0, observation=raw, must_go=True)
    server.SendObservations(send_bytes_in_chunks(pickle.dumps(obs), services_pb2.Observation, silent=True))
    torch.manual_seed(9)  # the server samples in its gRPC thread from torch's global generator
    t0 = time.perf_counter()
    reply = server.GetActions(services_pb2.Empty())
    latency = time.perf_counter() - t0
    chunk = pickle.loads(reply.data)
    served = torch.stack([a.get_action() for a in chunk]).numpy()
    assert [a.get_timestep() for a in chunk] == list(range(6)) and served.shape == (6, 4)

    local = wamkit.load_policy(folder)
    images = {c: torch.from_numpy(v).permute(2, 0, 1)[None].float() / 255 for c, v in cams.items()}
    torch.manual_seed(9)
    expected = local.predict_chunk(images, torch.from_numpy(state)[None], [raw["task"]])[0, :6].numpy()
    np.testing.assert_array_equal(served, expected)
    torch.manual_seed(10)
    assert not np.array_equal(local.predict_chunk(images, torch.from_numpy(state)[None], [raw["task"]])[0, :6].numpy(),
                              served)  # not a constant policy
    print(f"policy server: one chunk in {1000 * latency:.0f} ms (loopback, tiny model)")


def test_server_refuses_a_wamkit_folder_with_mismatched_features(folder):
    from lerobot_policy_wamkit.serve import robot_features

    with pytest.raises(ValueError, match="state_names has 2 names"):
        robot_features(folder, state_names=["x", "y"])


def test_the_documented_client_gets_a_chunk(server, folder):
    """docs/lerobot.md's client snippet, as written, against a local server: a chunk of 8 finite
    actions, timesteps 0..7, in the export's action width."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[3] / "docs" / "lerobot.md").read_text()
    (code,) = re.findall(r"<!-- worked example: run by plugins/lerobot_policy_wamkit/tests/test_serving.py[^\n]*\n"
                         r"```python\n(.*?)^```", doc, re.S | re.M)
    assert 'folder, address = "DIR", "127.0.0.1:8080"' in code
    code = code.replace('"DIR", "127.0.0.1:8080"', f"{str(folder)!r}, {server.address!r}")
    scope: dict = {}
    exec(compile(code, "docs/lerobot.md", "exec"), scope)
    actions = scope["actions"]
    assert actions.shape == (8, 4) and np.isfinite(actions).all()
    assert [a.get_timestep() for a in scope["chunk"]] == list(range(8))
