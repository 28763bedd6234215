"""`--policy.push_to_hub=true` without a token or a Hub is refused when training starts, not after it."""

from __future__ import annotations

import time
from types import SimpleNamespace

import httpx
import pytest
from factories import ENV, TINY_HEAD_FLAGS, grant_hub_access, make_config, make_stats, train_command
from huggingface_hub import HfApi
from huggingface_hub.errors import HfHubHTTPError

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact import hub_access
from lerobot_vlact.policies.vlact.hub_access import check_push_access

MODULE = "lerobot_vlact.policies.vlact.hub_access"
PUSH = SimpleNamespace(push_to_hub=True, repo_id="me/test")


def online(monkeypatch, token="hf_test_token"):
    monkeypatch.setattr(f"{MODULE}.constants", SimpleNamespace(HF_HUB_OFFLINE=False, ENDPOINT="https://hub.invalid"))
    monkeypatch.setattr(f"{MODULE}.get_token", lambda: token)


def test_offline_mode_is_named_with_the_flag_and_the_fix():
    assert hub_access.constants.HF_HUB_OFFLINE  # the tests run with HF_HUB_OFFLINE=1
    with pytest.raises(RuntimeError, match=r"--policy\.push_to_hub=true \(--policy\.repo_id=me/test\): .*HF_HUB_OFFLINE "
                                           r"is set.*--policy\.push_to_hub=false"):
        check_push_access(PUSH)


def test_no_token_is_refused(monkeypatch):
    online(monkeypatch, token=None)
    monkeypatch.setattr(HfApi, "whoami", lambda *a, **k: pytest.fail("no token: the Hub is not asked"))
    with pytest.raises(RuntimeError, match=r"--policy\.push_to_hub=true.*expected a Hugging Face token.*found none; "
                                           r"log in with `huggingface-cli login` \(or set HF_TOKEN\)"):
        check_push_access(PUSH)


def test_unreachable_hub_is_refused(monkeypatch):
    online(monkeypatch)

    def no_route(api, token=None, **kwargs):
        raise httpx.ConnectError("[Errno 101] Network is unreachable")

    monkeypatch.setattr(HfApi, "whoami", no_route)
    with pytest.raises(RuntimeError, match=r"--policy\.push_to_hub=true.*https://hub\.invalid\) is unreachable: "
                                           r"ConnectError: \[Errno 101\] Network is unreachable"):
        check_push_access(PUSH)


def test_a_hub_that_never_answers_is_refused_after_the_timeout(monkeypatch):
    online(monkeypatch)
    monkeypatch.setattr(HfApi, "whoami", lambda api, token=None, **kw: time.sleep(30))
    start = time.monotonic()
    with pytest.raises(RuntimeError, match=r"unreachable: TimeoutError: no answer from https://hub\.invalid within 0.3 s"):
        check_push_access(PUSH, timeout_s=0.3)
    assert time.monotonic() - start < 5


def test_a_rejected_token_is_refused(monkeypatch):
    online(monkeypatch)
    response = httpx.Response(401, request=httpx.Request("GET", "https://hub.invalid/api/whoami-v2"))

    def rejected(api, token=None, **kwargs):
        raise HfHubHTTPError("Invalid user token.", response=response)

    monkeypatch.setattr(HfApi, "whoami", rejected)
    with pytest.raises(RuntimeError, match=r"--policy\.push_to_hub=true.*the Hub rejected the token \(Invalid user token"):
        check_push_access(PUSH)


def test_a_known_token_passes_and_no_push_is_not_checked(monkeypatch):
    asked = []
    grant_hub_access(monkeypatch)
    monkeypatch.setattr(HfApi, "whoami", lambda api, token=None, **kw: asked.append(token) or {"name": "me"})
    check_push_access(PUSH)
    assert asked == ["hf_test_token"]
    check_push_access(SimpleNamespace(push_to_hub=False, repo_id=None))
    assert asked == ["hf_test_token"]


def test_only_a_training_run_checks(tiny_vlm, tmp_path):
    """A checkpoint whose config says push_to_hub=true loads offline for eval; a training run from it is refused."""
    config = make_config(tiny_vlm, push_to_hub=True, repo_id="me/test")
    VLActPolicy(config, dataset_stats=make_stats()).save_pretrained(tmp_path)
    restored = VLActPolicy.from_pretrained(tmp_path)
    assert restored.config.push_to_hub and not restored.starts_training_run
    meta = SimpleNamespace(root=None, features={}, robot_type="franka", fps=10)
    with pytest.raises(RuntimeError, match=r"--policy\.push_to_hub=true \(--policy\.repo_id=me/test\)"):
        VLActPolicy(make_config(tiny_vlm, push_to_hub=True, repo_id="me/test"), dataset_meta=meta)


@pytest.mark.subprocess
@pytest.mark.libero
@pytest.mark.slow
def test_lerobot_train_refuses_before_the_first_step(tiny_vlm, libero_demo, tmp_path):
    import subprocess

    out = tmp_path / "run"
    result = subprocess.run(train_command(tiny_vlm, libero_demo, out, *TINY_HEAD_FLAGS, image=64, push_to="me/test"),
                            env=ENV, capture_output=True, text=True, timeout=600)
    log = result.stdout + result.stderr
    assert result.returncode != 0, log[-3000:]
    assert "--policy.push_to_hub=true (--policy.repo_id=me/test): the Hub cannot be reached, HF_HUB_OFFLINE is set" in log
    assert "step:1" not in log and "step:" not in log
    assert not (out / "checkpoints").exists()
