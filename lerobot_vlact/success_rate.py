"""Success rates as people write them: "1 / 3 (33%; 95% interval 6-79%)".

The interval is Wilson's score interval at 95% (z = 1.96), which stays inside [0, 1] and is
honest at the small episode counts a simulator run on CPU affords.
"""

from __future__ import annotations

import math

Z95 = 1.959963984540054


def wilson_interval(successes: int, episodes: int, z: float = Z95) -> tuple[float, float]:
    """The (low, high) bounds of the Wilson score interval for `successes` of `episodes`, as fractions."""
    if episodes <= 0 or not 0 <= successes <= episodes:
        raise ValueError(f"success rate: expected 0 <= successes <= episodes and episodes > 0, found "
                         f"{successes} of {episodes}")
    p = successes / episodes
    centre = p + z * z / (2 * episodes)
    spread = z * math.sqrt(p * (1 - p) / episodes + z * z / (4 * episodes * episodes))
    scale = 1 + z * z / episodes
    return max(0.0, (centre - spread) / scale), min(1.0, (centre + spread) / scale)


def rate_text(successes: int, episodes: int) -> str:
    """`successes` of `episodes` with the percentage and its 95% interval, e.g. "1 / 3 (33%; 95% interval 6-79%)"."""
    low, high = wilson_interval(successes, episodes)
    return (f"{successes} / {episodes} ({100 * successes / episodes:.0f}%; "
            f"95% interval {100 * low:.0f}-{100 * high:.0f}%)")


def eval_rate_text(overall: dict) -> str:
    """The rate of a `lerobot-eval` eval_info.json's "overall" block (its `pc_success` and `n_episodes`)."""
    missing = sorted({"pc_success", "n_episodes"} - overall.keys())
    if missing:
        raise KeyError(f"eval_info.json 'overall': expected the keys pc_success and n_episodes, missing {missing}")
    episodes = int(overall["n_episodes"])
    return rate_text(round(float(overall["pc_success"]) * episodes / 100), episodes)
