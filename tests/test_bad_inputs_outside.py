"""Bad input to an outside method's entry (``fixture-bench evaluate --policy MODULE:FACTORY --checkpoints DIR`` and
``fixture_bench.harness.evaluate_checkpoints``): each is refused with a ``ValueError`` naming the value, before any
simulator starts (``no_sim`` makes every env factory fail the test), and fixture-bench never unpickles a
checkpoint file itself (the factory, the submitter's code, reads them)."""

from __future__ import annotations

import os
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fixture_bench.cards import load_card
from fixture_bench.harness.evaluate import CheckedPolicy, evaluate_checkpoints
from fixture_bench.harness.train import EvaluateConfig, evaluate_main

pytestmark = pytest.mark.timeout(120)
MODULE = "fb_outside_factory"  # written into tmp_path, put on sys.path by the `factory_module` fixture
FACTORY_CODE = '''
LOADED = []

def ok(path):
    LOADED.append(path)
    return lambda obs: obs[:, :8] * 0

def not_callable(path):
    return 42

def broken(path):
    raise RuntimeError("bad bytes")

NOT_A_FUNCTION = 3
'''


@pytest.fixture
def factory_module(tmp_path, monkeypatch):
    (tmp_path / f"{MODULE}.py").write_text(FACTORY_CODE)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield MODULE
    sys.modules.pop(MODULE, None)


def _checkpoints(folder: Path, names: list[str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).write_bytes(b"not read by fixture-bench")
    return folder


# every card checkpoint the quick profile evaluates up to 4000 steps (stride 4 of 500: 2000, 4000)
QUICK_4K = ["rl_model_2000_steps.zip", "rl_model_4000_steps.zip"]
GOOD = {"learner": "sb3-sac", "learner_version": "stable-baselines3 2.9.2", "learner_settings": '{"gamma": 0.8}'}

CLI_CASES = [
    # (id, checkpoint file names or None for no folder, EvaluateConfig fields over GOOD (policy added), message)
    ("policy-without-checkpoints", None, {"checkpoints": None}, r"needs both --policy MODULE:FACTORY and --checkpoints DIR"),
    ("checkpoints-without-policy", QUICK_4K, {"policy": None}, r"needs both --policy MODULE:FACTORY and --checkpoints DIR"),
    ("with-run-dir", QUICK_4K, {"run_dir": Path("runs/x")}, r"--run-dir is a run of ours"),
    ("learner-builtin-sac", QUICK_4K, {"learner": "sac"}, r"learner='sac' is a built-in learner's name"),
    ("learner-builtin-probe-suffix", QUICK_4K, {"learner": "probe+mine"}, r"learner='probe\+mine' is a built-in"),
    ("learner-double-underscore", QUICK_4K, {"learner": "my__sac"}, r"learner='my__sac' must be letters, digits"),
    ("learner-path", QUICK_4K, {"learner": "../x"}, r"learner='\.\./x' must be letters, digits"),
    ("version-missing", QUICK_4K, {"learner_version": None}, r"--learner-version is needed with --policy"),
    ("version-empty", QUICK_4K, {"learner_version": " "}, r"learner version=' ' must be non-empty printable text"),
    ("version-newline", QUICK_4K, {"learner_version": "2.9\n"}, r"learner version='2\.9\\n' must be non-empty printable"),
    ("settings-not-json", QUICK_4K, {"learner_settings": "gamma=0.8"}, r"--learner-settings='gamma=0\.8' is not JSON"),
    ("settings-a-list", QUICK_4K, {"learner_settings": "[0.8]"}, r"learner settings=\[0\.8\] must be a JSON object"),
    ("settings-nan", QUICK_4K, {"learner_settings": '{"gamma": NaN}'}, r"learner settings are not plain JSON"),
    ("wall-time-negative", QUICK_4K, {"training_wall_time_s": -1.0}, r"--training-wall-time-s=-1\.0 must be a finite"),
    ("wall-time-inf", QUICK_4K, {"training_wall_time_s": float("inf")}, r"--training-wall-time-s=inf must be a finite"),
    ("dir-missing", None, {}, r"--checkpoints .*/ckpts is not a folder"),
    ("dir-empty", [], {}, r"--checkpoints .*/ckpts holds no file matching --checkpoint-glob '\*'"),
    ("glob-matches-nothing", QUICK_4K, {"checkpoint_glob": "*.pt"}, r"holds no file matching --checkpoint-glob '\*\.pt'"),
    ("glob-with-separator", QUICK_4K, {"checkpoint_glob": "../*"}, r"--checkpoint-glob='\.\./\*' must be a file-name pattern"),
    ("no-step-in-a-name", QUICK_4K + ["final.zip"], {}, r"final\.zip: no training step in its name; allowed"),
    ("no-step-vecnormalize-beside", QUICK_4K + ["vecnormalize.pkl"], {}, r"vecnormalize\.pkl: no training step"),
    ("duplicate-steps", QUICK_4K + ["step_4000.pt"], {},
     r"rl_model_4000_steps\.zip and step_4000\.pt are both the checkpoint of step 4000"),
    ("step-beyond-the-budget", QUICK_4K + ["step_40500.pt"], {},
     r"checkpoint step 40500 is beyond task card 'peg_insertion''s budget of 40000 env steps"),
    ("step-off-the-card-grid", QUICK_4K + ["step_750.pt"], {}, r"checkpoint step 750 is not one of task card"),
    ("evaluated-step-missing", ["rl_model_500_steps.zip", "rl_model_4000_steps.zip"], {},
     r"profile 'quick' evaluates the checkpoints at steps \[2000, 4000\]; missing: \[2000\]"),
    ("paper-needs-every-checkpoint", QUICK_4K, {"profile": "paper"}, r"profile 'paper' evaluates .*missing: \[500, 1000"),
    ("policy-no-colon", QUICK_4K, {"policy": "examples.sb3_sac"}, r"--policy='examples\.sb3_sac' must be MODULE:FACTORY"),
    ("policy-bad-module-name", QUICK_4K, {"policy": "../x:f"}, r"'\.\./x' must be a dotted module name"),
    ("module-missing", QUICK_4K, {"policy": "no_such_module_fb:load"}, r"cannot import module 'no_such_module_fb'"),
    ("factory-missing", QUICK_4K, {"policy": f"{MODULE}:nope"}, rf"module '{MODULE}' .* has no 'nope'"),
    ("factory-not-callable", QUICK_4K, {"policy": f"{MODULE}:NOT_A_FUNCTION"}, r"'NOT_A_FUNCTION' is a int, not a callable"),
    ("factory-returns-no-policy", QUICK_4K, {"policy": f"{MODULE}:not_callable"},
     r"rl_model_2000_steps\.zip: the factory returned a int, not a callable policy"),
    ("factory-raises", QUICK_4K, {"policy": f"{MODULE}:broken"},
     r"rl_model_2000_steps\.zip: the factory failed to load it: RuntimeError: bad bytes"),
    ("seed-not-the-cards", QUICK_4K, {"seed": 7}, r"seed=7 is not one of task card 'peg_insertion'"),
    ("profile-unknown", QUICK_4K, {"profile": "fast"}, r"no profile 'fast'; allowed"),
    ("condition-unknown", QUICK_4K, {"condition": "bogus"}, r"no condition 'bogus'; allowed"),
]


@pytest.mark.parametrize("names, fields, message", [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_evaluate_policy_refuses_bad_arguments_before_any_env(tmp_path, no_sim, factory_module, names, fields, message):
    ckpts = tmp_path / "ckpts"
    if names is not None:
        _checkpoints(ckpts, names)
    cfg = {**GOOD, "policy": f"{factory_module}:ok", "checkpoints": ckpts, **fields}
    with pytest.raises(ValueError, match=message):
        evaluate_main(EvaluateConfig(results_dir=tmp_path / "results", **cfg))
    assert not (tmp_path / "results").exists()


OUTSIDE_ONLY_CASES = [
    ("version-without-policy", {"learner_version": "1.0"}, r"--learner-version is for an outside method's --policy"),
    ("settings-without-policy", {"learner_settings": "{}"}, r"--learner-settings is for an outside method's --policy"),
    ("unknown-learner-without-policy", {"learner": "sb3-sac"},
     r"--learner='sb3-sac' is not a built-in learner \(sac, ppo, probe\); an outside method's checkpoints need --policy"),
]


@pytest.mark.parametrize("fields, message", [c[1:] for c in OUTSIDE_ONLY_CASES], ids=[c[0] for c in OUTSIDE_ONLY_CASES])
def test_outside_options_need_the_policy(tmp_path, no_sim, fields, message):
    with pytest.raises(ValueError, match=message):
        evaluate_main(EvaluateConfig(results_dir=tmp_path / "results", **fields))


def test_an_existing_result_is_refused_before_any_checkpoint_is_loaded(tmp_path, no_sim, factory_module):
    res = tmp_path / "results" / "peg_insertion"
    res.mkdir(parents=True)
    (res / "sb3-sac__optimal__quick__seed0.json").write_text("{}")
    cfg = EvaluateConfig(results_dir=tmp_path / "results", policy=f"{factory_module}:ok",
                         checkpoints=_checkpoints(tmp_path / "ckpts", QUICK_4K), **GOOD)
    with pytest.raises(FileExistsError, match="refusing to overwrite the existing result file"):
        evaluate_main(cfg)
    assert sys.modules.get(factory_module) is None or not sys.modules[factory_module].LOADED


def test_the_cli_says_one_line_and_exits_2(tmp_path, no_sim, capsys):
    from fixture_bench.harness.evaluate_cli import main

    assert main(EvaluateConfig(results_dir=tmp_path / "r", policy="no_such_module_fb:f",
                               checkpoints=_checkpoints(tmp_path / "c", QUICK_4K), **GOOD)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fixture-bench evaluate: --policy='no_such_module_fb:f': cannot import") and "\n" not in err


class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_fixture_bench_never_unpickles_a_checkpoint_file(tmp_path, factory_module, monkeypatch):
    # pickle payloads as checkpoints: fixture-bench lists and hashes them, only the factory (here: one that reads
    # nothing) would load them; the run is stopped at the first env, after every fixture-bench check passed
    marker = tmp_path / "PWNED"
    ckpts = tmp_path / "ckpts"
    ckpts.mkdir()
    for n in QUICK_4K:
        (ckpts / n).write_bytes(pickle.dumps(_Payload(marker)))
    reached = []

    def stop(*args, **kwargs):
        reached.append(True)
        raise RuntimeError("stopped at the first env")

    import fixture_bench.vector.vec_env as vec

    monkeypatch.setattr(vec, "make_vec_env", stop)
    with pytest.raises(RuntimeError, match="stopped at the first env"):
        evaluate_main(EvaluateConfig(results_dir=tmp_path / "results", policy=f"{factory_module}:ok", checkpoints=ckpts,
                                     **GOOD))
    assert reached and not marker.exists()
    assert sorted(Path(p).name for p in sys.modules[factory_module].LOADED) == QUICK_4K  # each loaded once, up front


def _ok_policy(obs):
    return np.zeros((obs.shape[0], 8), np.float32)


API_CASES = [
    ("not-a-mapping", {"policies_by_step": [_ok_policy]}, r"policies_by_step must be a mapping"),
    ("empty", {"policies_by_step": {}}, r"no checkpoints to evaluate"),
    ("step-zero", {"policies_by_step": {0: _ok_policy}}, r"checkpoint step 0 must be an int >= 1"),
    ("step-bool", {"policies_by_step": {True: _ok_policy}}, r"checkpoint step True must be an int >= 1"),
    ("step-str", {"policies_by_step": {"500": _ok_policy}}, r"checkpoint step '500' must be an int >= 1"),
    ("interface-unknown", {"interface": "jax"}, r"interface='jax' is not allowed; allowed: numpy, torch"),
    ("reward-mode-unknown", {"reward_mode": "shaped"}, r"reward_mode='shaped' is not allowed"),
    ("seed-not-the-cards", {"seed": 3}, r"seed=3 is not one of task card 'peg_insertion'"),
    ("settings-not-a-dict", {"learner_settings": "gamma=0.8"}, r"learner settings='gamma=0\.8' must be a JSON object"),
    ("settings-not-json", {"learner_settings": {"f": _ok_policy}}, r"learner settings are not plain JSON"),
    ("wall-time-nan", {"training_wall_time_s": float("nan")}, r"training_wall_time_s=nan must be a finite number"),
    ("num-envs-0", {"num_envs": 0}, r"num_envs must be an int >= 1, got 0"),
]


@pytest.mark.parametrize("fields, message", [c[1:] for c in API_CASES], ids=[c[0] for c in API_CASES])
def test_evaluate_checkpoints_refuses_bad_arguments_before_any_env(tmp_path, no_sim, fields, message):
    args = {"policies_by_step": {500: _ok_policy}, "learner": "mine", "learner_version": "1.0",
            "learner_settings": {}, "seed": 0, "results_dir": tmp_path / "results", **fields}
    with pytest.raises(ValueError, match=message):
        evaluate_checkpoints(load_card("peg_insertion"), "optimal", **args)
    assert not (tmp_path / "results").exists()


POLICY_OUTPUT_CASES = [
    # (id, what the policy returns for 2 observations, message)
    ("one-row-for-two-envs", lambda obs: np.zeros(8), r"the policy returned actions of shape \(8,\) for 2 observations; expected \(2, 8\)"),
    ("wrong-action-size", lambda obs: np.zeros((2, 7)), r"the policy returned actions of shape \(2, 7\) for 2 observations"),
    ("nan", lambda obs: np.full((2, 8), np.nan), r"the policy returned non-finite actions"),
    ("inf-tensor", lambda obs: torch.full((2, 8), float("inf")), r"the policy returned non-finite actions"),
    ("not-numbers", lambda obs: {"a": 1}, r"the policy returned dict, not numbers"),
    ("none", lambda obs: None, r"the policy returned (NoneType, not numbers|actions of shape \(\))"),
]


@pytest.mark.parametrize("fn, message", [c[1:] for c in POLICY_OUTPUT_CASES], ids=[c[0] for c in POLICY_OUTPUT_CASES])
def test_a_policys_actions_are_checked_at_each_step(fn, message):
    policy = CheckedPolicy(fn, "numpy", 8, "the policy of checkpoint step 500")
    with pytest.raises(ValueError, match="^the policy of checkpoint step 500: " + message):
        policy(torch.zeros(2, 5))


@pytest.mark.parametrize("interface, kind", [("numpy", np.ndarray), ("torch", torch.Tensor)])
def test_a_policy_gets_its_interfaces_float32_batch(interface, kind):
    seen = []

    def fn(obs):
        seen.append(obs)
        return obs[:, :8] * 0 + 0.5

    out = CheckedPolicy(fn, interface, 8, "x")(torch.arange(20, dtype=torch.float64).reshape(2, 10))
    assert isinstance(seen[0], kind) and seen[0].dtype in (np.float32, torch.float32) and tuple(seen[0].shape) == (2, 10)
    assert out.dtype == torch.float32 and torch.equal(out, torch.full((2, 8), 0.5))
