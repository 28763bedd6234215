"""results.md (the table of docs/benchmarks.md) and learning.png of one bench/learning.py run."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def write_report(results: dict, workdir: Path) -> None:
    args = results["args"]
    lines = [f"{args['env']} task {args['task']}: {args['episodes']} expert episodes, {args['steps']} steps at batch "
             f"{args['batch']}, chunk {args['chunk']}, {args['eval_episodes']} eval episodes per point, "
             f"held-out split {args['eval_split']}", "",
             f"At episode start a policy blind to the images (the training episodes' mean first chunk) errs by "
             f"{results['blind_start_l1']:.4f}." if "blind_start_l1" in results else "", "",
             "| policy | step | success % | held-out L1 | at episode start | train wall time |",
             "|---|---|---|---|---|---|"]
    figure, (success_axis, error_axis) = plt.subplots(1, 2, figsize=(10, 4))
    for name, run in results["policies"].items():
        points = run["points"]
        for point in points:
            start = point.get("held_out_start_l1")  # absent from results.json of an older bench
            lines.append(f"| {name} | {point['step']} | {point['success']:.0f} | {point['held_out_l1']:.4f} | "
                         f"{'-' if start is None else f'{start:.4f}'} | {run['train_seconds'] / 60:.1f} min |")
        steps = [p["step"] for p in points]
        success_axis.plot(steps, [p["success"] for p in points], marker="o", label=name)
        error_axis.plot(steps, [p["held_out_l1"] for p in points], marker="o", label=name)
    success_axis.set(xlabel="training step", ylabel="success (%)", ylim=(-5, 105), title="simulator success")
    error_axis.set(xlabel="training step", ylabel="L1 (action units)", title="held-out action error")
    for axis in (success_axis, error_axis):
        axis.legend()
    figure.tight_layout()
    figure.savefig(workdir / "learning.png", dpi=100)
    (workdir / "results.md").write_text("\n".join(lines) + "\n")
