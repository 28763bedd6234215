"""A robot client that sends recorded dataset frames to a LeRobot policy server and gets action chunks back.

It is LeRobot's `robot_client` without a robot: the same handshake (`Ready`, then
`SendPolicyInstructions` with a pickled `RemotePolicyConfig`), the same `TimedObservation` streamed
with `send_bytes_in_chunks`, the same `GetActions` whose reply is a pickled list of `TimedAction`
(an empty reply when the server had no observation to act on), and the robot's features built
by LeRobot's `hw_to_dataset_features` as `map_robot_keys_to_lerobot_features` builds them from a robot.
Used by the serving tests and bench/serve_latency.py.
"""

from __future__ import annotations

import pickle  # nosec: LeRobot's protocol pickles its messages
import time
from typing import Any

import grpc
import numpy as np
import torch
from lerobot.async_inference.helpers import RemotePolicyConfig, TimedAction, TimedObservation
from lerobot.transport import services_pb2, services_pb2_grpc  # type: ignore
from lerobot.transport.utils import grpc_channel_options, send_bytes_in_chunks
from lerobot.utils.constants import OBS_IMAGES, OBS_STATE, OBS_STR
from lerobot.utils.feature_utils import hw_to_dataset_features


def robot_features(dataset_features: dict[str, dict]) -> dict[str, dict]:
    """The `lerobot_features` a robot with the dataset's state names and cameras would declare:
    {'observation.state': names..., 'observation.images.<cam>': (H, W, 3)}."""
    hardware: dict[str, Any] = {name: float for name in dataset_features[OBS_STATE]["names"]}
    for key, feature in dataset_features.items():
        if key.startswith(f"{OBS_IMAGES}.") and feature["dtype"] in ("image", "video"):
            hardware[key.removeprefix(f"{OBS_IMAGES}.")] = tuple(feature["shape"])
    return hw_to_dataset_features(hardware, OBS_STR, use_video=False)


def raw_observation(frame: dict, features: dict[str, dict], task: str) -> dict[str, Any]:
    """A dataset frame as a robot's `get_observation()` gives it: each state value under its name,
    each camera an (H, W, 3) uint8 array under its name, plus the task. The frame's images are float
    (3, H, W) in [0, 1] decoded from uint8 files, so the uint8 values are recovered exactly."""
    state = frame[OBS_STATE].tolist()
    raw: dict[str, Any] = dict(zip(features[OBS_STATE]["names"], state, strict=True))
    for key in (k for k in features if k.startswith(f"{OBS_IMAGES}.")):
        image = (frame[key] * 255).round().clamp(0, 255).to(torch.uint8)
        raw[key.removeprefix(f"{OBS_IMAGES}.")] = image.permute(1, 2, 0).numpy()
    raw["task"] = task
    return raw


def policy_batch(raw: dict[str, Any], features: dict[str, dict]) -> dict[str, Any]:
    """The same observation as a one-frame batch for the policy's own preprocessor (float images
    (1, 3, H, W) in [0, 1], state (1, D), task): what the server's chunk is compared with."""
    batch: dict[str, Any] = {
        OBS_STATE: torch.tensor([[raw[name] for name in features[OBS_STATE]["names"]]], dtype=torch.float32),
        "task": [raw["task"]],
    }
    for key in (k for k in features if k.startswith(f"{OBS_IMAGES}.")):
        image = np.asarray(raw[key.removeprefix(f"{OBS_IMAGES}.")])
        batch[key] = torch.from_numpy(image).permute(2, 0, 1).unsqueeze(0).float() / 255
    return batch


class RecordedClient:
    """One connection to a policy server at `address` ('host:port'); every call has `timeout` seconds."""

    def __init__(self, address: str, timeout: float = 60.0):
        self.timeout = timeout
        self.channel = grpc.insecure_channel(address, grpc_channel_options())
        grpc.channel_ready_future(self.channel).result(timeout=timeout)
        self.stub = services_pb2_grpc.AsyncInferenceStub(self.channel)

    def start(self, policy_path: str, features: dict[str, dict], actions_per_chunk: int, device: str = "cpu") -> None:
        """The stock handshake: the server resets, then loads the policy `policy_path` (policy type from its config)."""
        from lerobot.configs.policies import PreTrainedConfig

        policy_type = PreTrainedConfig.from_pretrained(policy_path).type
        setup = RemotePolicyConfig(policy_type, str(policy_path), features, actions_per_chunk, device)
        self.stub.Ready(services_pb2.Empty(), timeout=self.timeout)
        self.stub.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(setup)), timeout=self.timeout)

    def send(self, raw: dict[str, Any], timestep: int, must_go: bool = True) -> TimedObservation:
        """Streams one observation (must_go: the server predicts on it whatever the last one was)."""
        observation = TimedObservation(timestamp=time.time(), observation=raw, timestep=timestep, must_go=must_go)
        chunks = send_bytes_in_chunks(pickle.dumps(observation), services_pb2.Observation, silent=True)
        self.stub.SendObservations(chunks, timeout=self.timeout)
        return observation

    def get_actions(self) -> list[TimedAction]:
        """One GetActions call: the chunk of the latest queued observation, [] for an empty reply."""
        reply = self.stub.GetActions(services_pb2.Empty(), timeout=self.timeout)
        return pickle.loads(reply.data) if reply.data else []  # nosec

    def chunk(self, raw: dict[str, Any], timestep: int, attempts: int = 3) -> tuple[TimedObservation, list[TimedAction]]:
        """Sends `raw` and returns its chunk (GetActions is retried `attempts` times on empty replies)."""
        observation = self.send(raw, timestep)
        for _ in range(attempts):
            actions = self.get_actions()
            if actions:
                return observation, actions
        raise TimeoutError(f"no action chunk for observation #{timestep} after {attempts} GetActions calls")

    def close(self) -> None:
        self.channel.close()
