"""Serving a VLAct checkpoint through LeRobot's async inference stack (gRPC policy server, robot client).

Needs LeRobot's `async` extra (grpcio). `policy_server`: the `vlact-policy-server` command;
`observation_check`: observations checked against the policy's inputs; `recorded_client`: a robot
client that replays dataset frames (tests, bench/serve_latency.py).
"""
