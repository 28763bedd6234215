"""`vlact-policy-server`: LeRobot's async-inference policy server, with `vlact` among its policies.

LeRobot 0.6.1's server (lerobot/async_inference/policy_server.py) refuses any policy type outside
`SUPPORTED_POLICIES` (async_inference/constants.py) and has no option to extend it. This command
adds `vlact` to that list in its own process, then serves LeRobot's `PolicyServer` over LeRobot's
gRPC protocol (`lerobot.transport`), with the same flags (`--host --port --fps --inference_latency
--obs_queue_timeout`). Stock `robot_client --policy_type=vlact` talks to it unchanged.

What `VLActPolicyServer` adds to the stock server, by overriding its methods (the work stays LeRobot's):
- an observation that does not fit the policy (a missing camera, a state of the wrong size, an image
  not (H, W, 3)) is refused in `SendObservations` with gRPC status INVALID_ARGUMENT naming the key,
  what was expected and what was found (`observation_check`); it is never queued, so the next good
  observation is served. The stock server queues it and fails later inside `GetActions` with a bare
  KeyError that only its own log shows.
- `SendPolicyInstructions` refuses robot features that can never fit the policy (INVALID_ARGUMENT),
  so a stock robot_client stops at start-up with the message instead of streaming refused observations.
- an error while predicting a chunk answers that `GetActions` call with status INTERNAL and the
  error's message, where the stock server answers an empty reply that looks like "no observation".
LeRobot's stock client logs an error status and goes on (its calls catch `grpc.RpcError`).
"""

from __future__ import annotations

import threading
from concurrent import futures

import draccus
import grpc
from lerobot.async_inference.configs import PolicyServerConfig
from lerobot.async_inference.constants import SUPPORTED_POLICIES
from lerobot.async_inference.helpers import TimedAction, TimedObservation
from lerobot.async_inference.policy_server import PolicyServer
from lerobot.transport import services_pb2_grpc  # type: ignore

import lerobot_vlact.policies.vlact  # noqa: F401  (registers the `vlact` policy type and processor steps)

from .observation_check import features_mismatch, observation_mismatch

POLICY_TYPE = "vlact"


class ObservationMismatch(ValueError):
    """An observation the policy cannot read; its message names the key, expected and found."""


class VLActPolicyServer(PolicyServer):
    """LeRobot's `PolicyServer` whose bad inputs are answered with a gRPC error status (see module doc)."""

    def __init__(self, config: PolicyServerConfig):
        super().__init__(config)
        self._call = threading.local()  # per gRPC worker thread: the error of its current GetActions

    def SendPolicyInstructions(self, request, context):  # noqa: N802
        reply = super().SendPolicyInstructions(request, context)
        if self.policy is not None and self.policy.name == POLICY_TYPE:
            problem = features_mismatch(self.lerobot_features, self.policy)
            if problem is not None:
                self.policy = None  # nothing is served to features that cannot fit
                self.logger.error(f"Refused policy instructions: {problem}")
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, problem)
            if self.actions_per_chunk > self.policy.config.chunk_size:
                self.logger.warning(f"actions_per_chunk={self.actions_per_chunk} is more than the policy's "
                                    f"chunk_size={self.policy.config.chunk_size}: chunks hold "
                                    f"{self.policy.config.chunk_size} actions")
        return reply

    def SendObservations(self, request_iterator, context):  # noqa: N802
        try:
            return super().SendObservations(request_iterator, context)
        except ObservationMismatch as error:
            self.logger.error(f"Refused observation: {error}")
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(error))

    def _enqueue_observation(self, obs: TimedObservation) -> bool:
        """The stock queueing, for an observation that fits the policy; else `ObservationMismatch`."""
        if self.policy is None:
            raise ObservationMismatch("no policy is loaded: send SendPolicyInstructions (after Ready) first")
        problem = observation_mismatch(obs.get_observation(), self.lerobot_features, self.policy)
        if problem is not None:
            raise ObservationMismatch(f"observation #{obs.get_timestep()}: {problem}")
        return super()._enqueue_observation(obs)

    def GetActions(self, request, context):  # noqa: N802
        self._call.error = None
        reply = super().GetActions(request, context)
        if self._call.error is not None:
            error = self._call.error
            context.abort(grpc.StatusCode.INTERNAL, f"{type(error).__name__}: {error}")
        return reply

    def _predict_action_chunk(self, observation_t: TimedObservation) -> list[TimedAction]:
        """The stock chunk; an error is kept for `GetActions` to answer with (the stock one logs it only)."""
        try:
            return super()._predict_action_chunk(observation_t)
        except Exception as error:
            self._call.error = error
            raise


def allow_vlact() -> None:
    """Adds `vlact` to LeRobot's `SUPPORTED_POLICIES`, the list object that the stock
    `SendPolicyInstructions` checks (in this process only)."""
    if POLICY_TYPE not in SUPPORTED_POLICIES:
        SUPPORTED_POLICIES.append(POLICY_TYPE)


def main(argv: list[str] | None = None) -> None:
    """`vlact-policy-server --host=127.0.0.1 --port=8080 [--fps --inference_latency --obs_queue_timeout]`
    (LeRobot's `PolicyServerConfig`); serves until interrupted."""
    try:
        config = draccus.parse(PolicyServerConfig, args=argv)
    except draccus.utils.ParsingError as error:  # LeRobot's check (e.g. the port's range) is its cause
        raise SystemExit(f"vlact-policy-server: {error.__cause__ or error}") from error
    allow_vlact()
    policy_server = VLActPolicyServer(config)
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    services_pb2_grpc.add_AsyncInferenceServicer_to_server(policy_server, server)
    server.add_insecure_port(f"{config.host}:{config.port}")  # raises where the port cannot be bound
    server.start()
    policy_server.logger.info(f"vlact-policy-server: LeRobot's PolicyServer (with '{POLICY_TYPE}') "
                              f"on {config.host}:{config.port}")
    try:
        server.wait_for_termination()
    except KeyboardInterrupt:
        server.stop(grace=1).wait()


if __name__ == "__main__":
    main()
