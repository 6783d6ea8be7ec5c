"""Released policies: `ecd release` and every folder under policies/ (the shipped ones)."""

import json
from pathlib import Path

import pytest
from test_cli import TINY, assert_clean_error, invoke

from ecd_robot.policy import load_policy, resolve_policy
from ecd_robot.release import MAX_RELEASE_BYTES, sha256

POLICIES = Path(__file__).parent.parent / "policies"
RELEASED = sorted(p for p in POLICIES.glob("*") if (p / "policy.pt").is_file())


def check_card_matches_checkpoint(folder: Path) -> dict:
    card = json.loads((folder / "card.json").read_text())
    policy = load_policy(folder / "policy.pt")
    assert card["name"] == folder.name
    assert tuple(card["tasks"]) == policy.tasks
    assert card["obs_layout"] == policy.meta.obs_layout
    assert card["action_scale_m"] == policy.meta.action_scale_m
    assert card["policy_sha256"] == sha256(folder / "policy.pt")
    assert [r["task"] for r in card["metaworld"]] == list(policy.tasks)
    readme = (folder / "README.md").read_text()
    for row in card["metaworld"]:
        assert f"| {row['task']} | {row['success']:.2f} |" in readme
    assert sum(p.stat().st_size for p in folder.iterdir()) <= MAX_RELEASE_BYTES
    return card


@pytest.mark.parametrize("folder", RELEASED, ids=[p.name for p in RELEASED])
def test_every_released_policy_agrees_with_its_card(folder):
    card = check_card_matches_checkpoint(folder)
    assert card["trained_by"]["commit"] != "unknown"
    assert resolve_policy(folder.name).resolve() == (folder / "policy.pt").resolve()  # by name


def test_release_measures_and_writes_a_card(tmp_path):
    run = tmp_path / "run"
    assert invoke("train", *TINY, "--out", str(run)).exit_code == 0
    out = tmp_path / "policies"
    args = ["release", str(run), "--name", "tiny", "--out", str(out), "--episodes", "1",
            "--workers", "0"]  # fmt: skip
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    card = check_card_matches_checkpoint(out / "tiny")
    assert card["ur5e_sim"] == []  # window-close and faucet-close have no UR5e scene
    assert "None of its tasks has a UR5e scene" in (out / "tiny" / "README.md").read_text()
    assert {p.name for p in (out / "tiny").iterdir()} == {
        "policy.pt",
        "card.json",
        "README.md",
        "config.json",
        "metrics.jsonl",
        "summary.json",
    }
    assert resolve_policy(out / "tiny") == out / "tiny" / "policy.pt"
    assert_clean_error(invoke(*args), "exists; releases are never overwritten")
    assert_clean_error(invoke("release", str(run), "--name", "Bad Name", "--out", str(out)),
                       "release name")  # fmt: skip
    (run / "summary.json").write_text(json.dumps({"finished": False}))
    assert_clean_error(invoke("release", str(run), "--name", "x", "--out", str(out)),
                       "has not finished")  # fmt: skip
    assert not (out / "x").exists()


def test_demo_deploys_a_policy_records_it_and_says_how_to_view_it(tmp_path):
    from ecd_robot.recording.reader import load_episode

    run = tmp_path / "run"
    flags = [a for a in TINY]
    flags[flags.index("--sequence") + 1] = "push-v3"
    assert invoke("train", *flags, "--out", str(run)).exit_code == 0
    rec = tmp_path / "rec"
    result = invoke("demo", "--policy", str(run), "--tasks", "push-v3", "--episodes", "1",
                    "--max-steps", "15", "--record-dir", str(rec))  # fmt: skip
    assert result.exit_code == 0, result.output
    assert f"view {rec}" in result.output and "UR5e (sim) success" in result.output
    (recording,) = rec.glob("*.mcap")
    episode = load_episode(recording)
    assert episode.outcome["steps"] == 15 and not episode.problems
    assert_clean_error(invoke("demo", "--policy", "no-such-policy"), "no policy 'no-such-policy'")


def test_deployment_moves_by_the_checkpoints_action_scale(tmp_path):
    import dataclasses

    import numpy as np

    from ecd_robot.control.action_adapter import ActionAdapter
    from ecd_robot.deploy.policies import open_policy
    from ecd_robot.policy import PolicyMeta, identity_normalisation, save_policy
    from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

    spec = NetworkSpec(12, 4, 1, hidden_size=16, hidden_layers=2)
    mean, std = identity_normalisation(12)
    meta = PolicyMeta(("push-v3",), "cw12", spec, mean, std, action_scale_m=0.02)
    save_policy(tmp_path / "policy.pt", MultiHeadActor(spec), meta)
    head = open_policy(str(tmp_path)).head("push-v3")  # a folder resolves to its policy.pt
    assert head.action_scale_m == 0.02 and head(np.zeros(12)).shape == (4,)
    goal = ActionAdapter(scale_m=head.action_scale_m)(np.array([1.0, 0, 0, 0]), np.zeros(3))
    assert abs(np.linalg.norm(goal) - 0.02) < 1e-12  # a full action: the checkpoint's 2 cm
    default = dataclasses.replace(meta, action_scale_m=0.01)
    assert default.action_scale_m == ActionAdapter().scale_m
