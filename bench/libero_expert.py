"""What a LIBERO action achieves, and how well the scripted expert does, in the real simulator.

1. Command response: from a fresh reset, hold one constant command for 25 control steps and
   report the end effector's mean displacement per step over steps 10-24 (settled), per unit of
   command, for translation (z) and rotation (about z), next to what ``output_max`` asks for.
2. Expert: ``--episodes`` episodes of ``PickPlaceExpert`` (init states 0..N-1, env seeds
   seed..seed+N-1): success (LIBERO's flag), steps to success, and the share of frames that pass
   the cleaning rule's velocity bounds (0.5 m/s, 1.0 rad/s per component) when a command is
   converted with ``output_max`` per step at the env's fps.

    .venv/bin/python bench/libero_expert.py --episodes 10
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from lerobot_vlact.demo.pick_place_expert import PickPlaceExpert
from lerobot_vlact.demo.record_libero_demo import SceneObjects, make_eval_envs

SETTLE, HOLD = 10, 25


def _controller(vec):
    return vec.envs[0].unwrapped._env.env.robots[0].controller


def command_response(vec, dim: int, magnitude: float) -> float:
    """Settled per-step eef displacement (m, or rad for dims 3-5) for a constant command."""
    raw, _ = vec.reset(seed=[0])
    poses = []
    for _ in range(HOLD):
        action = np.zeros(7)
        action[dim], action[6] = magnitude, -1.0
        raw, *_ = vec.step(action[None])
        poses.append((raw["robot_state"]["eef"]["pos"][0].copy(), raw["robot_state"]["eef"]["mat"][0].copy()))
    if dim < 3:
        steps = [abs(b[0][dim] - a[0][dim]) for a, b in zip(poses, poses[1:])]
    else:
        steps = [np.linalg.norm(Rotation.from_matrix(b[1] @ a[1].T).as_rotvec()) for a, b in zip(poses, poses[1:])]
    return float(np.mean(steps[SETTLE:]))


def run_expert(vec, episodes: int, max_steps: int, seed: int, fps: int, output_max: np.ndarray):
    rows = []
    for ep in range(episodes):
        raw, _ = vec.reset(seed=[seed + ep])
        scene, expert = SceneObjects(vec), PickPlaceExpert()
        actions, success = [], False
        for _ in range(max_steps):
            eef = raw["robot_state"]["eef"]["pos"][0]
            action = expert.act(eef, scene.pos(scene.target), scene.pos(scene.place))
            actions.append(action)
            raw, _, term, trunc, info = vec.step(action[None])
            success = bool(np.asarray(info["is_success"])[0])
            if term[0] or trunc[0]:
                break
        velocity = np.abs(np.array(actions)[:, :6]) * output_max * fps
        passing = (velocity[:, :3] <= 0.5).all(1) & (velocity[:, 3:] <= 1.0).all(1)
        rows.append((success, len(actions), float(passing.mean())))
        print(f"episode {ep}: success={success} steps={len(actions)} frames passing velocity rule "
              f"{passing.mean():.3f} max |command| {np.abs(np.array(actions)[:, :3]).max():.2f}", flush=True)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--task-id", type=int, default=0)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--max-steps", type=int, default=280)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=int, default=64, help="camera size (does not change the physics)")
    p.add_argument("--skip-response", action="store_true")
    a = p.parse_args()
    fps = 20
    envs, _ = make_eval_envs(a.suite, [a.task_id], fps, a.max_steps, a.size, a.size)
    vec = envs[a.task_id]
    vec.reset(seed=[a.seed])
    output_max = np.asarray(_controller(vec).output_max, dtype=np.float64)
    print(f"controller {type(_controller(vec)).__name__}: output_max {output_max.tolist()} per step at {fps} Hz")
    if not a.skip_response:
        for dim, name, magnitudes in ((2, "translation z", (0.1, 0.2, 0.4, 1.0)), (5, "rotation z", (0.05, 0.1, 0.2))):
            for m in magnitudes:
                d = command_response(vec, dim, m)
                print(f"{name} command {m:.2f}: {d:.5f} per step -> {d / m:.5f} per unit "
                      f"({d / m / output_max[dim]:.3f} of output_max {output_max[dim]})", flush=True)
    t0 = time.time()
    rows = run_expert(vec, a.episodes, a.max_steps, a.seed, fps, output_max)
    won = [n for s, n, _ in rows if s]
    print(f"expert on {a.suite} task {a.task_id}: {len(won)}/{len(rows)} succeeded; steps to success "
          f"min {min(won, default=0)} median {int(np.median(won)) if won else 0} max {max(won, default=0)}; "
          f"frames passing the velocity rule {min(r[2] for r in rows):.3f} (worst episode); "
          f"{time.time() - t0:.0f}s")
    vec.close()


if __name__ == "__main__":
    main()
