"""The study's matrix: rows the pre-training head sets, columns the fine-tuning heads, as the paper's tables.

Per entry: the simulator success rate (`lerobot-eval`'s eval_info.json, when the study names an
environment) and the held-out action error (the last `held-out:` line that VLAct logs in the
fine-tuning run: the mean |predicted - recorded| per action element in the dataset's units), each
with its difference from the from-scratch row ([] in `head_sets`) where the study has that row.
Writes results.json, results.md and heatmap.png in `output_dir`; an entry not finished is blank.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from .cells import Cell, folder, row_name
from .run import DONE, LOG
from .spec import Study

HELD_OUT = re.compile(r"held-out: \d+ frames, (.*) \(l1 in")


def held_out_l1(log: Path, head: str) -> float | None:
    """The fine-tuning head's held-out L1 from the last evaluation its run logged, or None."""
    lines = HELD_OUT.findall(log.read_text()) if log.is_file() else []
    values = dict(item.split("=") for item in lines[-1].split()) if lines else {}
    return float(values[f"l1_{head}"]) if f"l1_{head}" in values else None


def success(study: Study, cell: Cell) -> float | None:
    info = folder(study, cell.name) / "eval" / "eval_info.json"
    if not (folder(study, cell.name) / DONE).is_file() or not info.is_file():
        return None
    return float(json.loads(info.read_text())["overall"]["pc_success"])


def collect(study: Study, cells: list[Cell]) -> dict:
    entries = {}
    for cell in cells:
        if cell.kind not in ("finetune", "eval"):
            continue
        entry = entries.setdefault((row_name(cell.row), cell.head), {"row": row_name(cell.row), "head": cell.head})
        if cell.kind == "finetune":
            done = (folder(study, cell.name) / DONE).is_file()
            entry["held_out_l1"] = held_out_l1(folder(study, cell.name) / LOG, cell.head) if done else None
            entry["checkpoint"] = str(folder(study, cell.name) / "train" / "checkpoints" / "last" / "pretrained_model")
        else:
            entry["success"] = success(study, cell)
            entry["eval"] = str(folder(study, cell.name) / "eval")
    rows = [row_name(h) for h in study.head_sets]
    for (row, head), entry in entries.items():
        for metric in ("success", "held_out_l1"):
            base = entries.get(("scratch", head), {}).get(metric)
            value = entry.get(metric)
            entry[f"{metric}_delta"] = value - base if value is not None and base is not None and row != "scratch" else None
    return {"study": str(study.path), "rows": rows, "heads": list(study.finetune_heads),
            "environment": list(study.eval_flags) if study.eval_flags is not None else None,
            "entries": list(entries.values())}


def _cell_text(entry: dict, metric: str, fmt: str) -> str:
    value, delta = entry.get(metric), entry.get(f"{metric}_delta")
    if value is None:
        return "-"
    return format(value, fmt) + (f" ({format(delta, '+' + fmt)})" if delta is not None else "")


def markdown(results: dict) -> str:
    by_key = {(e["row"], e["head"]): e for e in results["entries"]}
    tables = [("success", "success rate (%), Δ vs from scratch", ".1f")] if results["environment"] else []
    tables.append(("held_out_l1", "held-out action error (L1, dataset units), Δ vs from scratch", ".4f"))
    out = [f"# Head-transfer study ({results['study']})", ""]
    for metric, title, fmt in tables:
        out += [f"## {title}", "", "| pre-training heads | " + " | ".join(results["heads"]) + " |",
                "|---|" + "---|" * len(results["heads"])]
        out += [f"| {row} | " + " | ".join(_cell_text(by_key.get((row, h), {}), metric, fmt) for h in results["heads"])
                + " |" for row in results["rows"]]
        out.append("")
    return "\n".join(out)


def heatmap(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    by_key = {(e["row"], e["head"]): e for e in results["entries"]}
    metrics = (["success"] if results["environment"] else []) + ["held_out_l1"]
    figure, axes = plt.subplots(1, len(metrics), figsize=(2 + (3 + 1.5 * len(results["heads"])) * len(metrics),
                                                           1.5 + 0.6 * len(results["rows"])), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        grid = np.array([[by_key.get((r, h), {}).get(metric) for h in results["heads"]] for r in results["rows"]],
                        dtype=float)
        image = ax.imshow(grid, cmap="YlGn" if metric == "success" else "YlGn_r", aspect="auto")
        ax.set_xticks(range(len(results["heads"])), results["heads"])
        ax.set_yticks(range(len(results["rows"])), results["rows"])
        ax.set_xlabel("fine-tuning head")
        if ax is axes[0][0]:
            ax.set_ylabel("pre-training heads")
        ax.set_title("success (%)" if metric == "success" else "held-out L1")
        for (i, j), value in np.ndenumerate(grid):
            red, green, blue, _ = image.cmap(image.norm(value))
            dark = not np.isnan(value) and 0.299 * red + 0.587 * green + 0.114 * blue < 0.5
            ax.text(j, i, "-" if np.isnan(value) else f"{value:.3g}", ha="center", va="center",
                    color="w" if dark else "k")
        figure.colorbar(image, ax=ax)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def write_results(study: Study, cells: list[Cell]) -> dict:
    results = collect(study, cells)
    study.output_dir.mkdir(parents=True, exist_ok=True)
    (study.output_dir / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    (study.output_dir / "results.md").write_text(markdown(results))
    heatmap(results, study.output_dir / "heatmap.png")
    return results
