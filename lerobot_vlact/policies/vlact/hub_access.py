"""`--policy.push_to_hub=true` is checked when a training run starts, not after it.

LeRobot pushes once, after the last step: with no token or no Hub, a whole run ended in
`OfflineModeIsEnabled` and its checkpoint was never uploaded. `check_push_access` asks the Hub
who the token belongs to (huggingface_hub's own `get_token` and `HfApi.whoami`, bounded by a
timeout) before the first step, and names the flag and the fix when it cannot push.
"""

from __future__ import annotations

import threading

from huggingface_hub import HfApi, constants, get_token
from huggingface_hub.errors import HfHubHTTPError

WHOAMI_TIMEOUT_S = 10.0
FIX = ("log in with `huggingface-cli login` (or set HF_TOKEN), or train without pushing: "
       "--policy.push_to_hub=false")


def _whoami(token: str, timeout_s: float) -> dict:
    """`HfApi().whoami`, or TimeoutError after `timeout_s` (the Hub's client itself waits forever)."""
    result: dict = {}

    def ask() -> None:
        try:
            result["answer"] = HfApi().whoami(token=token)
        except Exception as error:  # re-raised in the caller's thread
            result["error"] = error

    thread = threading.Thread(target=ask, daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise TimeoutError(f"no answer from {constants.ENDPOINT} within {timeout_s:g} s")
    if "error" in result:
        raise result["error"]
    return result["answer"]


def check_push_access(config, timeout_s: float = WHOAMI_TIMEOUT_S) -> None:
    """Refuse `push_to_hub` without a usable token and a reachable Hub (nothing to check otherwise)."""
    if not config.push_to_hub:
        return
    flag = f"--policy.push_to_hub=true (--policy.repo_id={config.repo_id})"
    if constants.HF_HUB_OFFLINE:
        raise RuntimeError(f"{flag}: the Hub cannot be reached, HF_HUB_OFFLINE is set; unset HF_HUB_OFFLINE and "
                           f"{FIX}")
    token = get_token()
    if token is None:
        raise RuntimeError(f"{flag}: expected a Hugging Face token to push with, found none; {FIX}")
    try:
        _whoami(token, timeout_s)
    except HfHubHTTPError as error:
        status = getattr(error.response, "status_code", None)
        if status == 401:
            raise RuntimeError(f"{flag}: the Hub rejected the token ({error}); {FIX}") from None
        raise RuntimeError(f"{flag}: the Hub answered {status} to a token check ({error}); {FIX}") from None
    except Exception as error:
        raise RuntimeError(f"{flag}: the Hub ({constants.ENDPOINT}) is unreachable: {type(error).__name__}: "
                           f"{error}; check the network, or {FIX}") from None
