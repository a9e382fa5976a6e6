"""lerobot's async-inference policy server with wamkit policies.

    python -m lerobot_policy_wamkit.serve --host=127.0.0.1 --port=8080 [PolicyServerConfig flags]

runs lerobot's own ``lerobot.async_inference.policy_server.serve`` unchanged. Two things make a
``wamkit`` policy servable there: this package is imported first (lerobot's server does not call
``register_third_party_plugins``, so it would not know the type), and ``wamkit`` joins the
server's list of accepted policy types (``SUPPORTED_POLICIES`` in lerobot 0.6.1 is a fixed
list). A robot client then sends ``RemotePolicyConfig(policy_type="wamkit",
pretrained_name_or_path=<a wamkit export folder>, lerobot_features=..., actions_per_chunk=N)``
and raw observations as for any lerobot policy; :func:`robot_features` gives the
``lerobot_features`` of a folder for a client that has no lerobot robot object (a simulator).
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import lerobot_policy_wamkit  # noqa: F401  (registers the policy type and processor steps)


def allow_wamkit() -> None:
    """Accept policy type ``wamkit`` in lerobot's policy server (idempotent)."""
    from lerobot.async_inference import constants

    if "wamkit" not in constants.SUPPORTED_POLICIES:
        constants.SUPPORTED_POLICIES.append("wamkit")  # the server holds this same list object


def robot_features(folder: str | Path, state_names: Sequence[str] | None = None) -> dict[str, dict]:
    """The robot-side ``lerobot_features`` for a wamkit export folder: one float per state
    dimension (``state_names``, default ``state_0`` ...) and each camera as an ``(H, W, 3)`` image
    under its camera name — what ``map_robot_keys_to_lerobot_features(robot)`` gives for a robot
    with these motors and cameras. Raw observations then carry ``{name: float}`` per state
    dimension, ``{camera: uint8 [H, W, 3]}`` and ``task``."""
    from lerobot.utils.feature_utils import hw_to_dataset_features

    cfg = json.loads((Path(folder) / "config.json").read_text())
    feats = cfg["input_features"]
    dim = feats["observation.state"]["shape"][0]
    names = list(state_names) if state_names is not None else [f"state_{i}" for i in range(dim)]
    if len(names) != dim:
        raise ValueError(f"state_names has {len(names)} names, the policy's observation.state has {dim} dimensions")
    hw: dict = {n: float for n in names}
    for key, ft in feats.items():
        if ft["type"] == "VISUAL":
            if not key.startswith("observation.images."):
                raise ValueError(f"{folder}: camera key {key} was renamed for a lerobot env (wamkit export --rename); "
                                 f"robot clients send observation.images.<camera>: serve an export without --rename")
            c, h, w = ft["shape"]
            hw[key.removeprefix("observation.images.")] = (h, w, c)
    return hw_to_dataset_features(hw, "observation", use_video=False)


@contextmanager
def local_server(log_dir: str | Path | None = None, **config) -> Iterator:
    """lerobot's ``PolicyServer`` on a free loopback port, in this process (tests, benchmarks):
    yields a connected ``AsyncInferenceStub`` (its ``address``: ``host:port``, for a second
    client). ``config``: ``PolicyServerConfig`` fields. The
    server writes its log file to ``<log_dir>/logs/`` (lerobot writes to ``./logs``); default: a
    temporary folder, removed again, so nothing lands in the working directory."""
    import contextlib
    import tempfile
    from concurrent import futures

    import grpc
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.transport import services_pb2_grpc

    allow_wamkit()
    grpc_server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    port = grpc_server.add_insecure_port("127.0.0.1:0")  # a free port, bound here: no race
    with contextlib.ExitStack() as stack:
        where = log_dir or stack.enter_context(tempfile.TemporaryDirectory(prefix="wamkit-policy-server-"))
        with contextlib.chdir(where):
            # lerobot opens the server's log file when this module is first imported (relative path)
            from lerobot.async_inference.policy_server import PolicyServer

            policy_server = PolicyServer(PolicyServerConfig(host="127.0.0.1", port=port, **config))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(policy_server, grpc_server)
    grpc_server.start()
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    try:
        stub = services_pb2_grpc.AsyncInferenceStub(channel)
        stub.address = f"127.0.0.1:{port}"
        yield stub
    finally:
        channel.close()
        policy_server.stop()
        grpc_server.stop(grace=None)


def main() -> None:
    allow_wamkit()
    from lerobot.async_inference.policy_server import serve

    serve()


if __name__ == "__main__":
    main()
