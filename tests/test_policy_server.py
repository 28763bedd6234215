"""vlact-policy-server: LeRobot's async-inference PolicyServer serving a tiny VLAct checkpoint to a client
built from LeRobot's own client pieces (gRPC stubs, TimedObservation, send_bytes_in_chunks).

The chunks it returns equal the policy's own chunk on the same inputs through the same processors, timed
as LeRobot's server times them; a malformed observation gets INVALID_ARGUMENT naming the key, and the
next observation is served. LeRobot's stock RobotClient, on a robot replaying recorded frames, runs
through it too.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import grpc
import pytest
import torch
from factories import CAMERAS, CHUNK, ENV, STATE_DIM, TINY_HEADS, make_policy, stop_process
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.robots import Robot, RobotConfig

from lerobot_vlact.serving.recorded_client import (
    RecordedClient,
    policy_batch,
    raw_observation,
    robot_features,
)

STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
               "gripper_qpos_left", "gripper_qpos_right"]  # the recorded LIBERO demo's (demo/record_libero_demo.py)
FPS = 20  # the LIBERO demo's


def save_checkpoint(vlm: str, folder: Path, size: int, **overrides) -> Path:
    """A tiny VLAct checkpoint as a training run saves it (weights, config.json, both processors),
    cameras `size` x `size`: the recorded frames' size, so the server's resize keeps them as they are."""
    features = {**{cam: PolicyFeature(FeatureType.VISUAL, (3, size, size)) for cam in CAMERAS},
                "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,))}
    for part in make_policy(vlm, input_features=features, **overrides):
        part.save_pretrained(folder)
    return folder


def policy_chunk(checkpoint: Path, raw: dict, features: dict, seed: int | None = None) -> torch.Tensor:
    """(chunk_size, action_dim): the policy's own chunk on the observation, through its saved processors."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_vlact import VLActPolicy

    policy = VLActPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    if seed is not None:
        torch.manual_seed(seed)
    return post(policy.predict_action_chunk(pre(policy_batch(raw, features))))[0]


def assert_chunk(actions, observation, expected: torch.Tensor) -> None:
    """The server's TimedActions: the expected actions, from the observation's timestep on, one per
    environment step of 1 / FPS after the observation's timestamp (LeRobot's `_time_action_chunk`)."""
    assert [a.get_timestep() for a in actions] == list(range(observation.timestep, observation.timestep + len(expected)))
    steps = [a.get_timestamp() - observation.timestamp for a in actions]
    assert steps == pytest.approx([i / FPS for i in range(len(expected))], abs=1e-6)
    torch.testing.assert_close(torch.stack([a.get_action() for a in actions]), expected, rtol=0, atol=1e-6)


def refused(call, *args) -> str:
    """The details of the INVALID_ARGUMENT status that `call(*args)` gets."""
    with pytest.raises(grpc.RpcError) as error:
        call(*args)
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT, error.value.details()
    return error.value.details()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """`python -m lerobot_vlact.serving.policy_server` (what vlact-policy-server runs) on a free localhost
    port, in a folder of its own (LeRobot's server logs to ./logs); (address, process). Stopped at the end."""
    folder = tmp_path_factory.mktemp("server")
    port = free_port()
    log = (folder / "server.log").open("w")
    process = subprocess.Popen([sys.executable, "-m", "lerobot_vlact.serving.policy_server", "--host=127.0.0.1",
                                f"--port={port}", f"--fps={FPS}", "--inference_latency=0", "--obs_queue_timeout=5"],
                               cwd=folder, env=ENV, stdout=log, stderr=subprocess.STDOUT)
    try:
        yield f"127.0.0.1:{port}", process
    finally:
        stop_process(process)
        log.close()


@pytest.mark.subprocess
@pytest.mark.libero
def test_the_server_returns_the_policys_chunks_on_recorded_libero_frames_and_survives_bad_input(
        tiny_vlm, libero_demo, server, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    address, process = server
    dataset = LeRobotDataset("local/libero_demo", root=libero_demo)
    features = robot_features(dataset.meta.features)
    assert features["observation.state"]["names"] == STATE_NAMES
    frames = [dataset[i] for i in (0, 7)]
    size = frames[0][CAMERAS[0]].shape[-1]
    checkpoint = save_checkpoint(tiny_vlm, tmp_path / "checkpoint", size)  # OFT: one deterministic pass
    raws = [raw_observation(frame, features, frame["task"]) for frame in frames]
    expected = [policy_chunk(checkpoint, raw, features) for raw in raws]

    client = RecordedClient(address, timeout=120)
    try:
        client.start(str(checkpoint), features, actions_per_chunk=CHUNK)
        for timestep, raw, chunk in zip((0, 7), raws, expected):
            assert_chunk(*client.chunk(raw, timestep)[::-1], chunk)

        no_camera = {k: v for k, v in raws[0].items() if k != "image2"}
        assert refused(client.send, no_camera, 8) == (
            "observation #8: camera 'observation.images.image2': expected in the observation under 'image2', "
            "found images ['image']")
        short_state = {k: v for k, v in raws[0].items() if k != "gripper_qpos_right"}
        assert refused(client.send, short_state, 9) == (
            f"observation #9: 'observation.state': expected 8 values named {STATE_NAMES}, found 7 "
            "(missing ['gripper_qpos_right'])")
        assert_chunk(*client.chunk(raws[1], 10)[::-1], expected[1])  # served again

        seven = {**features, "observation.state": {**features["observation.state"], "shape": (7,),
                                                   "names": STATE_NAMES[:7]}}
        assert refused(client.start, str(checkpoint), seven, CHUNK) == (
            "'observation.state': expected 8 values (the policy's input feature), found 7 in the robot "
            f"client's features: {STATE_NAMES[:7]}")
        client.start(str(checkpoint), features, actions_per_chunk=CHUNK)
        assert_chunk(*client.chunk(raws[0], 11)[::-1], expected[0])
    finally:
        client.close()
    assert process.poll() is None  # still serving


def test_a_bad_server_flag_gets_lerobots_own_message(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # LeRobot's server logs to ./logs from the moment it is imported
    from lerobot_vlact.serving.policy_server import main

    with pytest.raises(SystemExit, match=r"^vlact-policy-server: Port must be between 1 and 65535, got 0$"):
        main(["--port=0"])


@pytest.fixture
def in_process_server(tmp_path, monkeypatch):
    """VLActPolicyServer on a gRPC server in this process (127.0.0.1, a port the OS picks), `vlact`
    allowed for this test only: (address, servicer)."""
    monkeypatch.chdir(tmp_path)  # LeRobot's server logs to ./logs from the moment it is imported
    from concurrent import futures

    from lerobot.async_inference import policy_server as stock
    from lerobot.async_inference.configs import PolicyServerConfig
    from lerobot.transport import services_pb2_grpc

    from lerobot_vlact.serving.policy_server import VLActPolicyServer

    monkeypatch.setattr(stock, "SUPPORTED_POLICIES", [*stock.SUPPORTED_POLICIES, "vlact"])
    servicer = VLActPolicyServer(PolicyServerConfig(host="127.0.0.1", fps=FPS, inference_latency=0,
                                                    obs_queue_timeout=5))
    grpc_server = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(servicer, grpc_server)
    port = grpc_server.add_insecure_port("127.0.0.1:0")
    grpc_server.start()
    try:
        yield f"127.0.0.1:{port}", servicer
    finally:
        grpc_server.stop(grace=None).wait(timeout=30)


def synthetic_observation(features: dict, seed: int, size: int) -> dict:
    """A robot observation with random cameras and state, as `raw_observation` shapes one."""
    g = torch.Generator().manual_seed(seed)
    frame = {cam: torch.randint(0, 256, (3, size, size), generator=g).float() / 255 for cam in CAMERAS}
    frame["observation.state"] = torch.randn(STATE_DIM, generator=g)
    return raw_observation(frame, features, "pick up the black bowl")


def test_a_flow_head_chunk_is_the_policys_under_the_same_seed_cut_to_actions_per_chunk(
        tiny_vlm, in_process_server, tmp_path, monkeypatch):
    """The PI head draws its noise from torch's global generator, which the server's worker thread shares
    here: seeded alike, the served chunk is the policy's; actions_per_chunk=2 keeps its first 2 actions.
    A failing prediction answers INTERNAL with its message; an empty task, INVALID_ARGUMENT; both leave
    the server serving."""
    address, servicer = in_process_server
    size = 32
    features = robot_features({"observation.state": {"names": STATE_NAMES},
                               **{cam: {"dtype": "image", "shape": (size, size, 3)} for cam in CAMERAS}})
    checkpoint = save_checkpoint(tiny_vlm, tmp_path / "checkpoint", size, heads=["pi"], **TINY_HEADS)
    raw = synthetic_observation(features, seed=1, size=size)
    expected = policy_chunk(checkpoint, raw, features, seed=5)
    assert expected.shape == (CHUNK, 7)

    client = RecordedClient(address, timeout=120)
    try:
        client.start(str(checkpoint), features, actions_per_chunk=2)
        torch.manual_seed(5)
        observation, actions = client.chunk(raw, 3)
        assert_chunk(actions, observation, expected[:2])

        assert refused(client.send, {**raw, "task": ""}, 4) == (
            "observation #4: 'task': expected a non-empty instruction in the observation "
            "(robot_client --task=...), found ''")
        channels_first = {**raw, "image": raw["image"].transpose(2, 0, 1)}  # channels first
        assert refused(client.send, channels_first, 5) == (
            f"observation #5: camera 'observation.images.image': expected an (H, W, 3) RGB image, "
            f"found shape (3, {size}, {size})")

        def broken(*args, **kwargs):
            raise RuntimeError("the head ran out of memory")

        with monkeypatch.context() as patch:
            patch.setattr(servicer.policy, "predict_action_chunk", broken)
            client.send(raw, 6)
            with pytest.raises(grpc.RpcError) as error:
                client.get_actions()
            assert error.value.code() == grpc.StatusCode.INTERNAL
            assert error.value.details() == "RuntimeError: the head ran out of memory"

        torch.manual_seed(5)
        observation, actions = client.chunk(raw, 7)
        assert_chunk(actions, observation, expected[:2])
    finally:
        client.close()


@RobotConfig.register_subclass("vlact_test_replay")
@dataclass
class ReplayRobotConfig(RobotConfig):
    """A robot that replays a recorded LeRobot dataset (`root`), without the camera `drop_camera`."""

    root: str = ""
    drop_camera: str | None = None


class ReplayRobot(Robot):
    """Each `get_observation` is the next recorded frame (state by motor name, (H, W, 3) uint8 cameras);
    `send_action` keeps what it is sent. LeRobot's `make_robot_from_config` finds it beside its config."""

    config_class = ReplayRobotConfig
    name = "vlact_test_replay"

    def __init__(self, config: ReplayRobotConfig):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        super().__init__(config)
        self.dataset = LeRobotDataset("local/libero_demo", root=config.root)
        features = robot_features(self.dataset.meta.features)
        self.features = {k: v for k, v in features.items() if k != f"observation.images.{config.drop_camera}"}
        self.frame, self.sent, self.connected = 0, [], False

    @property
    def observation_features(self) -> dict:
        cameras = {k.removeprefix("observation.images."): tuple(v["shape"]) for k, v in self.features.items()
                   if k.startswith("observation.images.")}
        return {**{name: float for name in self.features["observation.state"]["names"]}, **cameras}

    @property
    def action_features(self) -> dict:
        return {name: float for name in self.dataset.meta.features["action"]["names"]}

    @property
    def is_connected(self) -> bool:
        return self.connected

    def connect(self, calibrate: bool = True) -> None:
        self.connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict:
        frame = self.dataset[self.frame % len(self.dataset)]
        self.frame += 1
        raw = raw_observation(frame, self.features, "")
        del raw["task"]  # the client adds its --task
        return raw

    def send_action(self, action: dict) -> dict:
        self.sent.append(action)
        return action

    def disconnect(self) -> None:
        self.connected = False


def stock_client(address: str, checkpoint: Path, root: Path, folder: Path, drop_camera: str | None = None):
    """LeRobot's RobotClient as `robot_client` builds it, on a ReplayRobot; latest_only aggregation,
    so each executed action is one the server sent."""
    from lerobot.async_inference.configs import RobotClientConfig
    from lerobot.async_inference.robot_client import RobotClient

    robot = ReplayRobotConfig(root=str(root), drop_camera=drop_camera, calibration_dir=folder / "calibration")
    return RobotClient(RobotClientConfig(
        policy_type="vlact", pretrained_name_or_path=str(checkpoint), robot=robot, actions_per_chunk=CHUNK,
        task="pick up the alphabet soup and place it in the basket", server_address=address, fps=FPS,
        chunk_size_threshold=0.5, aggregate_fn_name="latest_only"))


@pytest.mark.subprocess
@pytest.mark.libero
def test_the_stock_robot_client_runs_a_flow_head_policy_and_stops_at_refused_features(
        tiny_vlm, libero_demo, server, tmp_path, monkeypatch):
    """LeRobot's own RobotClient (its action-receiving thread and control loop, queue threshold,
    aggregation) on a robot replaying the recorded frames, served a PI-head checkpoint: every chunk holds
    chunk_size actions from its observation's timestep on, and every executed action is one of them.
    A robot without a camera the policy reads stops at start-up with the server's message."""
    monkeypatch.chdir(tmp_path)  # LeRobot's client logs to ./logs
    address, process = server
    checkpoint = save_checkpoint(tiny_vlm, tmp_path / "checkpoint", 64, heads=["pi"], **TINY_HEADS)
    client = stock_client(address, checkpoint, libero_demo, tmp_path)
    received = []
    aggregate = client._aggregate_action_queues

    def keep(actions, aggregate_fn=None):  # what the receiving thread gets, before it queues it
        received.append(actions)
        aggregate(actions, aggregate_fn)

    client._aggregate_action_queues = keep
    assert client.start()
    threads = [threading.Thread(target=client.receive_actions, daemon=True),
               threading.Thread(target=client.control_loop, kwargs={"task": client.config.task}, daemon=True)]
    for thread in threads:
        thread.start()
    deadline = time.monotonic() + 120
    while len(client.robot.sent) < 3 * CHUNK and time.monotonic() < deadline:
        time.sleep(0.1)
    client.shutdown_event.set()
    for thread in threads:
        thread.join(timeout=30)
    robot = client.robot
    client.stop()

    assert len(robot.sent) >= 3 * CHUNK and len(received) >= 3
    for chunk in received:
        steps = [a.get_timestep() for a in chunk]
        assert steps == list(range(steps[0], steps[0] + CHUNK))
    served = [a.get_action() for chunk in received for a in chunk]
    names = list(robot.action_features)
    for action in robot.sent:
        executed = torch.tensor([action[name] for name in names])
        assert any(torch.equal(executed, candidate.float()) for candidate in served), executed

    refused_client = stock_client(address, checkpoint, libero_demo, tmp_path, drop_camera="image2")
    assert not refused_client.start()  # the stock client logs the server's INVALID_ARGUMENT and stops
    refused_client.stop()
    assert process.poll() is None
