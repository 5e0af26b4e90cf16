"""studies/policy_trace.py on a tiny SAC run's checkpoint: every step of every episode traced, the summary's medians
and percentiles those of the traces, the TCP's height that of the env, and a missing info key named with the allowed
ones."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(240)


def test_policy_trace_of_an_untrained_checkpoint(tiny_sac_checkpoint, load_script, capsys, tmp_path):
    mod = load_script("policy_trace")
    out_file = tmp_path / "trace.json"
    args = [str(tiny_sac_checkpoint), "--fixture", "optimal", "--keys", "reference_distance", "--episodes", "3",
            "--steps", "100", "1", "50", "--out", str(out_file)]
    out = mod.main(args)
    episodes = out["episodes"]
    assert [ep["seed"] for ep in episodes] == [10000, 10001, 10002]
    assert all(len(ep["steps"]) == 100 and ep["first_success"] is None for ep in episodes)  # the card's 100 steps
    assert all(len(s["action"]) == 3 and all(abs(x) <= 1 for x in s["action"]) for ep in episodes for s in ep["steps"])
    assert [r["step"] for r in out["summary"]] == [1, 50, 100]
    for r in out["summary"]:
        for key in ("reference_distance", *mod.BUILT_IN):
            values = [ep["steps"][r["step"] - 1][key] for ep in episodes]
            assert r[key] == pytest.approx(tuple(np.percentile(values, [50, 10, 90])))
            assert r[key][1] <= r[key][0] <= r[key][2]
        assert r["episodes"] == 3
    # the peg starts above the box: the TCP is higher than the hole's entrance at the first step
    assert all(ep["steps"][0][mod.TCP_KEY] > 0 for ep in episodes)
    # the fingers settle on the peg in the first steps and no more than that
    assert all(0 <= ep["steps"][0][mod.GRASP_KEY] < 5 for ep in episodes)
    # distances move: the trace is of steps, not of one state repeated
    assert len({s["reference_distance"] for s in episodes[0]["steps"]}) > 10
    printed = capsys.readouterr().out
    assert "success_once 0/3" in printed and "reference_distance median [p10, p90]" in printed
    written = json.loads(out_file.read_text())
    assert written["summary"] == json.loads(json.dumps(out["summary"]))
    # the file says what ran it: the command and the checkout's commit when it started
    assert written["command"].startswith("python ") and len(written["machine"]["git"]["commit"]) == 40
    with pytest.raises(FileExistsError):
        mod.main(args)  # the JSON is not silently overwritten
    with pytest.raises(ValueError, match=r"no per-step info \['bolt_angle_deg'\]; its scalar entries: .*reference_distance"):
        mod.main([str(tiny_sac_checkpoint), "--keys", "bolt_angle_deg", "--episodes", "1"])
    with pytest.raises(SystemExit):
        mod.main([str(tiny_sac_checkpoint), "--keys", "reference_distance", "--steps", "0"])


def test_grasp_slip_is_the_held_points_displacement_in_the_tcp_frame(load_script):
    """A hand-made TCP and held object: the object slid 3 mm along the TCP's x, or the TCP turned with it (no slip)."""
    import math
    from types import SimpleNamespace

    import torch
    from mani_skill.utils.structs.pose import Pose

    mod = load_script("policy_trace")
    pts = torch.tensor([[[0.1, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, -0.05]]])
    q90 = torch.tensor([[math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]])  # 90 deg about z
    tcp = Pose.create_from_pq(torch.tensor([[0.3, 0.1, 0.2]]), q90)

    def u_of(tcp_pose, points):
        return SimpleNamespace(agent=SimpleNamespace(tcp=SimpleNamespace(pose=tcp_pose)),
                               held_object_points=lambda: points)

    start = mod.held_points_in_tcp(u_of(tcp, pts + tcp.p[:, None]))
    torch.testing.assert_close(start[0], torch.tensor([0.0, -0.1, 0.0]), atol=1e-6, rtol=0)  # world x is TCP -y
    # the object slides 3 mm along world y, i.e. along the TCP's x
    slid = mod.held_points_in_tcp(u_of(tcp, pts + tcp.p[:, None] + torch.tensor([0.0, 0.003, 0.0])))
    assert float(torch.linalg.norm(slid - start, dim=-1).max()) * 1000 == pytest.approx(3.0, abs=1e-3)
    # hand and object turn together by 90 deg about the TCP's position: nothing moved in the grasp
    turned_tcp = Pose.create_from_pq(tcp.p, torch.tensor([[0.0, 0.0, 0.0, 1.0]]))  # 180 deg about z
    rot = torch.tensor([[math.cos(math.pi / 2), -math.sin(math.pi / 2), 0.0],
                        [math.sin(math.pi / 2), math.cos(math.pi / 2), 0.0], [0.0, 0.0, 1.0]])
    turned = mod.held_points_in_tcp(u_of(turned_tcp, (pts[0] @ rot.T)[None] + tcp.p[:, None]))
    torch.testing.assert_close(turned, start, atol=1e-6, rtol=0)


def _retrained_as(checkpoint, tmp_path, env_kwargs: dict):
    """A copy of ``checkpoint`` whose run config says it trained with ``env_kwargs``."""
    import torch

    ckpt = torch.load(checkpoint, weights_only=True)
    ckpt["config"]["env_kwargs"] = {**ckpt["config"]["env_kwargs"], **env_kwargs}
    out = tmp_path / "as_trained.pt"
    torch.save(ckpt, out)
    return out


IMPEDANCE_RUN = {"control_mode": "pd_ee_impedance_pos_held", "task_config": {"grip_force_limit_n": 70.0}}


@pytest.mark.parametrize("given, error", [
    ({}, None),
    ({"control_mode": "pd_ee_impedance_pos_held"}, None),
    ({"task_config": {"grip_force_limit_n": 70}}, None),
    ({"control_mode": "pd_ee_delta_pos_held"}, r"trained with control_mode='pd_ee_impedance_pos_held', not 'pd_ee_delta_pos_held'"),
    ({"task_config": {}}, r"trained with task_config=\{'grip_force_limit_n': 70.0\}, not \{\}"),
    ({"task_config": {"grip_force_limit_n": 100}}, r"not \{'grip_force_limit_n': 100\}"),
], ids=["nothing-given", "same-mode", "same-variant", "other-mode", "shipped-variant", "other-variant"])
def test_a_checkpoint_runs_under_the_control_and_variant_it_trained_with(tiny_sac_checkpoint, tmp_path, given, error):
    from fixture_bench.harness.record import checkpoint_env_kwargs

    ckpt = _retrained_as(tiny_sac_checkpoint, tmp_path, IMPEDANCE_RUN)
    if error:
        with pytest.raises(ValueError, match=error):
            checkpoint_env_kwargs(ckpt, "FixturePegInsertion-v2", given)
    else:
        assert checkpoint_env_kwargs(ckpt, "FixturePegInsertion-v2", {**given, "max_episode_steps": 7}) == {
            **IMPEDANCE_RUN, "max_episode_steps": 7}


def test_a_default_run_checkpoint_keeps_the_task_default(tiny_sac_checkpoint):
    from fixture_bench.harness.record import checkpoint_env_kwargs

    assert checkpoint_env_kwargs(tiny_sac_checkpoint, "FixturePegInsertion-v2") == {"control_mode": "pd_ee_delta_pos_held"}
    with pytest.raises(ValueError, match="trained with control_mode='pd_ee_delta_pos_held'"):
        checkpoint_env_kwargs(tiny_sac_checkpoint, "FixturePegInsertion-v2", {"control_mode": "pd_ee_impedance_pos_held"})


class _Built(Exception):
    pass


@pytest.mark.parametrize("script", ["policy_trace", "policy_on_funnel_seeds", "peg_policy_tip_offsets"])
def test_the_checkpoint_studies_build_the_run_s_env(tiny_sac_checkpoint, tmp_path, load_script, monkeypatch, script):
    """Before, each study made the task's default env whatever the run trained under: an impedance policy ran under IK."""
    mod = load_script(script)
    ckpt = _retrained_as(tiny_sac_checkpoint, tmp_path, IMPEDANCE_RUN)
    seen = {}

    def make(env_id, **kwargs):
        seen.update(kwargs)
        raise _Built

    monkeypatch.setattr(mod, "make_single_env", make)
    with pytest.raises(_Built):
        if script == "policy_trace":
            mod.trace(ckpt, "optimal", [10000], ["reference_distance"])
        else:
            mod.main([str(ckpt), "--episodes", "1"] if script == "peg_policy_tip_offsets" else [str(ckpt)])
    assert {k: seen[k] for k in IMPEDANCE_RUN} == IMPEDANCE_RUN
