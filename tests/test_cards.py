"""Task cards: the installed peg card agrees with the env, and every malformed card fails with a clear error."""

from __future__ import annotations

import math
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from mani_skill.utils.registration import REGISTERED_ENVS

import fixture_bench  # noqa: F401  (registers the tasks)
from fixture_bench.cards import (REQUIRED_CONDITIONS, check_card_against_env, cards_dir, list_cards, load_card, load_card_file)
from fixture_bench.scripted import PEG_POLICIES, WRENCH_POLICIES

REPO = Path(__file__).resolve().parents[1]
PEG_CARD = REPO / "tasks" / "peg_insertion.toml"
PEG_ID = "FixturePegInsertion-v2"


def test_installed_cards_are_the_checkouts_tasks_folder():
    installed = sorted(f.name for f in cards_dir().iterdir() if f.name.endswith(".toml"))
    assert installed == sorted(p.name for p in (REPO / "tasks").glob("*.toml"))
    assert "peg_insertion.toml" in installed


def test_peg_card_fields():
    card = load_card("peg_insertion")
    assert card.env_id == PEG_ID
    assert card.name == "peg_insertion"
    # the paper's insertion protocol (Section V-A)
    assert (card.protocol.training_steps, card.protocol.checkpoint_interval_steps,
            card.protocol.evaluation_steps_per_checkpoint) == (40000, 500, 5000)
    assert len(card.protocol.checkpoint_steps) == 80 and card.protocol.checkpoint_steps[-1] == 40000
    assert card.max_episode_steps == REGISTERED_ENVS[PEG_ID].max_episode_steps == 100
    assert card.scripted_probe == "wall_probe" and card.scripted_probe in PEG_POLICIES
    assert tuple(card.conditions)[:3] == REQUIRED_CONDITIONS
    assert {c: card.condition_kwargs(c)["fixture"] for c in REQUIRED_CONDITIONS} == {c: c for c in REQUIRED_CONDITIONS}
    assert len(card.evaluation_seeds) == len(set(card.evaluation_seeds)) >= 100
    # enough seeds for 5000 evaluation steps even with 10-step episodes
    assert len(card.evaluation_seeds) * 10 >= card.protocol.evaluation_steps_per_checkpoint


def test_load_by_name_env_id_and_path_agree():
    by_name, by_id, by_path = load_card("peg_insertion"), load_card(PEG_ID), load_card(PEG_CARD)
    assert by_name.env_id == by_id.env_id == by_path.env_id
    assert by_name.evaluation_seeds == by_id.evaluation_seeds == by_path.evaluation_seeds
    assert dict(by_name.conditions) == dict(by_path.conditions)
    assert [c.name for c in list_cards()].count("peg_insertion") == 1


def test_condition_kwargs_are_copies():
    card = load_card("peg_insertion")
    kw = card.condition_kwargs("optimal")
    kw["fixture"] = "none"
    assert card.condition_kwargs("optimal")["fixture"] == "optimal"
    with pytest.raises(TypeError):
        card.conditions["optimal"]["fixture"] = "none"
    with pytest.raises(ValueError, match=r"no condition 'optimum'; allowed: none, suboptimal, optimal"):
        card.condition_kwargs("optimum")


def test_unknown_card_lists_the_installed_ones():
    with pytest.raises(ValueError, match=r"no task card named 'peg'.*peg_insertion \(FixturePegInsertion-v2\)"):
        load_card("peg")


@pytest.mark.parametrize("name", ["peg_insertion", "wrench", "shallow_insertion"])
def test_card_pose_space_is_the_envs(name):
    # the card reads it from the env class without building an env: it must be what a built env reports
    card = load_card(name)
    space = card.fixture_pose_space
    env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                   fixture_frame=space.frame)
    try:
        base = env.unwrapped
        box = base.fixture_pose_space
        assert tuple(base.fixture_pose_names) == space.names
        assert tuple(base.fixture_spec.parameterization.units) == space.units
        np.testing.assert_allclose(box.low, space.low, atol=1e-6)
        np.testing.assert_allclose(box.high, space.high, atol=1e-6)
    finally:
        env.close()


def test_peg_pose_space_bounds():
    space = load_card("peg_insertion").fixture_pose_space
    assert space.names == ("x", "y", "theta") and space.units == ("m", "m", "rad") and space.frame == "task"
    assert space.low == pytest.approx((-0.12, -0.12, -math.pi / 2)) and space.high == pytest.approx((0.12, 0.12, math.pi / 2))


def test_wrench_card_fields():
    card = load_card("wrench")
    assert card.env_id == "FixtureWrench-v1"
    # the paper's wrench protocol (Section V-A) and its metric
    assert (card.protocol.training_steps, card.protocol.checkpoint_interval_steps,
            card.protocol.evaluation_steps_per_checkpoint) == (17500, 100, 5000)
    assert len(card.protocol.checkpoint_steps) == 175
    assert card.metric == "turning_rate"
    assert card.max_episode_steps == REGISTERED_ENVS[card.env_id].max_episode_steps == 50
    assert card.scripted_probe in WRENCH_POLICIES
    # the public code ends an episode in the -1 region: every condition sets the shared switch, no special case
    assert all(card.condition_kwargs(c)["terminate_when_far"] is True for c in REQUIRED_CONDITIONS)
    assert len(card.evaluation_seeds) * card.max_episode_steps >= card.protocol.evaluation_steps_per_checkpoint
    assert card.profile("quick").evaluated_steps(card.protocol.checkpoint_steps) == tuple(range(2500, 17501, 2500))


@pytest.mark.parametrize("name", [c.name for c in list_cards()])
def test_check_card_against_env_builds_every_condition(name):
    check_card_against_env(load_card(name))


def test_check_card_against_env_catches_a_metric_the_task_does_not_report(tmp_path):
    text = PEG_CARD.read_text().replace('metric = "success_once"', 'metric = "turning_rate"')
    card = load_card_file(_write(tmp_path, text))
    with pytest.raises(ValueError, match=r"metric='turning_rate' needs info \['bolt_angle_deg'\], which FixturePegInsertion-v2"):
        check_card_against_env(card)


def test_a_card_that_still_declares_a_pose_space_is_refused(tmp_path):
    text = PEG_CARD.read_text() + '\n[fixture_pose_space]\nframe = "task"\nnames = ["x"]\nunits = ["m"]\nlow = [0.0]\nhigh = [1.0]\n'
    with pytest.raises(ValueError, match=r"\[fixture_pose_space\] is no card field any more: the card reads the pose space "
                                         r"from the env class"):
        load_card_file(_write(tmp_path, text))


# --------------------------------------------------------------------------------------------- #
# Malformed cards: each edit of the peg card must fail with the field and the bad value named
# --------------------------------------------------------------------------------------------- #
def _write(tmp_path: Path, text: str, name: str = "bad_card") -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def _replace(old: str, new: str):
    def edit(text: str) -> str:
        assert old in text, f"the peg card no longer contains {old!r}; update this test"
        return text.replace(old, new, 1)
    return edit


def _append(extra: str):
    return lambda text: text + "\n" + extra + "\n"


def _insert_top(line: str):
    return lambda text: line + "\n" + text


def _drop_table(name: str):
    def edit(text: str) -> str:
        out, n = re.subn(rf"\[{name}\]\n.*?(?=\n\[)", "", text, count=1, flags=re.S)
        assert n == 1, f"the peg card has no [{name}] table; update this test"
        return out
    return edit


BAD_CARDS = {
    "carried results not a table": (lambda text: _insert_top('carried_results = "FixturePegInsertion-v1"')(
                                        _replace('[carried_results]\n"FixturePegInsertion-v1" = ["sparse"]', "")(text)),
                                    r"\[carried_results\] must map earlier env IDs to reward modes"),
    "carried results of its own version": (_replace('"FixturePegInsertion-v1" = ["sparse"]', '"FixturePegInsertion-v2" = ["sparse"]'),
                                           r"'FixturePegInsertion-v2' is not an earlier version of FixturePegInsertion-v2 "
                                           r"\(one of FixturePegInsertion-v0 .. FixturePegInsertion-v1\)"),
    "carried results of another task": (_replace('"FixturePegInsertion-v1" = ["sparse"]', '"FixtureWrench-v1" = ["sparse"]'),
                                        r"'FixtureWrench-v1' is not an earlier version of FixturePegInsertion-v2"),
    "carried unknown reward mode": (_replace('"FixturePegInsertion-v1" = ["sparse"]', '"FixturePegInsertion-v1" = ["spares"]'),
                                    r"FixturePegInsertion-v1 = \['spares'\] must be a non-empty list of distinct reward modes of sparse, dense"),
    "carried nothing": (_replace('"FixturePegInsertion-v1" = ["sparse"]', '"FixturePegInsertion-v1" = []'),
                        r"FixturePegInsertion-v1 = \[\] must be a non-empty list"),
    "unknown top key": (_insert_top("colour = 'red'"), r"unknown key\(s\) \['colour'\]; allowed: env_id"),
    "missing key": (_replace('scripted_probe = "wall_probe"', ""), r"missing key\(s\) \['scripted_probe'\]"),
    "max steps a string": (_replace("max_episode_steps = 100", 'max_episode_steps = "100"'),
                           r"max_episode_steps must be an integer, got '100'"),
    "max steps zero": (_replace("max_episode_steps = 100", "max_episode_steps = 0"), r"max_episode_steps must be positive, got 0"),
    "unknown env id": (_replace('env_id = "FixturePegInsertion-v2"', 'env_id = "PegInsertionSide-v1"'),
                       r"env_id='PegInsertionSide-v1' is not a registered fixture-bench task \(a FixtureTaskEnv\)"),
    "unknown probe": (_replace('scripted_probe = "wall_probe"', 'scripted_probe = "wall_prob"'),
                      r"scripted_probe='wall_prob' is not a scripted policy; known: .*wall_probe"),
    "training steps zero": (_replace("training_steps = 40000", "training_steps = 0"), r"\[protocol\] training_steps must be positive, got 0"),
    "negative checkpoint interval": (_replace("checkpoint_interval_steps = 500", "checkpoint_interval_steps = -500"),
                                     r"checkpoint_interval_steps must be positive, got -500"),
    "float evaluation steps": (_replace("evaluation_steps_per_checkpoint = 5000", "evaluation_steps_per_checkpoint = 5000.0"),
                               r"evaluation_steps_per_checkpoint must be an integer, got 5000.0"),
    "interval above training": (_replace("checkpoint_interval_steps = 500", "checkpoint_interval_steps = 50000"),
                                r"checkpoint_interval_steps=50000 exceeds training_steps=40000"),
    "unknown protocol key": (_replace("training_steps = 40000", "training_steps = 40000\nwarmup_steps = 10"),
                             r"\[protocol\]: unknown key\(s\) \['warmup_steps'\]"),
    "seed count zero": (_replace("count = 500", "count = 0"), r"evaluation_seeds count must be positive, got 0"),
    "negative seed start": (_replace("start = 10000", "start = -1"), r"evaluation_seeds start must be an integer >= 0, got -1"),
    "validation overlaps evaluation": (_replace("start = 20000", "start = 10400"),
                                       r"evaluation_seeds and validation_seeds must be disjoint; both hold \[10400, 10401, 10402, 10403, 10404\]"),
    "training resets overlap evaluation": (_replace("start = 1073741824\ncount = 1073741824", "start = 10490\ncount = 1000"),
                                           r"evaluation_seeds and training_reset_seeds must be disjoint; both hold \[10490, 10491, 10492, 10493, 10494\]"),
    "training resets overlap validation": (_replace("start = 1073741824\ncount = 1073741824", "start = 20499\ncount = 5"),
                                           r"validation_seeds and training_reset_seeds must be disjoint; both hold \[20499\]"),
    "validation seed beyond 32 bits": (_replace("start = 20000", "start = 4294967290"),
                                       r"validation_seeds must be below 4294967296 \(ManiSkill's seeds are 32-bit\), got 4294967789"),
    "training resets beyond 32 bits": (_replace("start = 1073741824\ncount = 1073741824", "start = 1073741824\ncount = 4294967296"),
                                       r"training_reset_seeds: start \+ count = 5368709120 exceeds 4294967296"),
    "training resets as a list": (lambda text: _insert_top("training_reset_seeds = [1, 2]")(_drop_table("training_reset_seeds")(text)),
                                  r"training_reset_seeds must be a table \{start = ..., count = ...\}, got \[1, 2\]"),
    "training resets without count": (_replace("start = 1073741824\ncount = 1073741824", "start = 1073741824"),
                                      r"training_reset_seeds: missing key\(s\) \['count'\]"),
    "validation count zero": (_replace("start = 20000\ncount = 500", "start = 20000\ncount = 0"),
                              r"validation_seeds count must be positive, got 0"),
    "missing validation seeds": (_replace("[validation_seeds]", "[validation_seeds_old]"),
                                 r"unknown key\(s\) \['validation_seeds_old'\]"),
    "unknown fixture mode": (_replace('[conditions.optimal]\nfixture = "optimal"', '[conditions.optimal]\nfixture = "optimall"'),
                             r"\[conditions.optimal\]: unknown fixture mode 'optimall'; allowed: none, optimal, suboptimal, blocking, custom"),
    "missing condition": (_replace('[conditions.suboptimal]\nfixture = "suboptimal"', ""),
                          r"missing condition\(s\) \['suboptimal'\]"),
    "condition without fixture": (_replace('[conditions.none]\nfixture = "none"', "[conditions.none]\nphysical_fixture = false"),
                                  r"\[conditions.none\]: missing key 'fixture'"),
    "unknown env kwarg": (_append("[conditions.extra]\nfixture = 'optimal'\nfixtur_frame = 'task'"),
                          r"\[conditions.extra\]: FixturePegInsertion-v2 takes no keyword 'fixtur_frame'; accepted: .*fixture_frame"),
    "kwarg of wrong type": (_append("[conditions.extra]\nfixture = 'optimal'\nphysical_fixture = 'yes'"),
                            r"physical_fixture='yes' has the wrong type; FixturePegInsertion-v2 expects bool"),
    "harness kwarg": (_append("[conditions.extra]\nfixture = 'optimal'\nnum_envs = 4"),
                      r"num_envs=4 is chosen by the harness or the learner"),
    "bad uncertainty value": (_append("[conditions.extra]\nfixture = 'optimal'\nuncertainty = {sigma_along_m = -1.0}"),
                              r"uncertainty: .* is not a valid UncertaintyConfig: UncertaintyConfig.sigma_along_m must be a finite number >= 0, got -1.0"),
    "unknown uncertainty field": (_append("[conditions.extra]\nfixture = 'optimal'\nuncertainty = {sigma_alng_m = 0.01}"),
                                  r"is not a valid UncertaintyConfig: .*sigma_alng_m"),
    "unknown frame kwarg": (_append("[conditions.extra]\nfixture = 'optimal'\nfixture_frame = 'world'"),
                            r"unknown fixture_frame 'world'; allowed: task, table"),
    "custom without pose": (_append("[conditions.extra]\nfixture = 'custom'"), r"fixture='custom' needs fixture_pose = \[x, y, theta\]"),
    "custom pose outside": (_append("[conditions.extra]\nfixture = 'custom'\nfixture_pose = [0.5, 0.0, 0.0]"),
                            r"fixture_pose x=0.5 m is outside the pose space \[-0.12, 0.12\]"),
    "pose without custom": (_append("[conditions.extra]\nfixture = 'optimal'\nfixture_pose = [0.02, 0.0, 0.0]"),
                            r"fixture_pose is only used with fixture='custom', got fixture='optimal'"),
    "field without fixture": (_append("[conditions.extra]\nfixture = 'none'\npotential_field = true"),
                              r"potential_field=true needs a fixture pose"),
    "condition not a table": (_append("[conditions]\nextra = 3"), r"\[conditions.extra\] must be a table of gym.make kwargs, got 3"),
    "invalid toml": (_append("this is = = not toml"), r"not valid TOML"),
}


@pytest.mark.parametrize("case", list(BAD_CARDS), ids=list(BAD_CARDS))
def test_malformed_card_raises_a_clear_error(tmp_path, case):
    edit, message = BAD_CARDS[case]
    path = _write(tmp_path, edit(PEG_CARD.read_text()))
    with pytest.raises(ValueError, match=message) as err:
        load_card_file(path)
    assert str(path) in str(err.value) or "bad_card" in str(err.value)


def _with_seed_list(seeds: str) -> str:
    """The peg card with its [evaluation_seeds] table replaced by a top-level list."""
    text, n = re.subn(r"\[evaluation_seeds\]\n.*?(?=\n\[)", "", PEG_CARD.read_text(), count=1, flags=re.S)
    assert n == 1, "the peg card has no [evaluation_seeds] table; update this test"
    return f"evaluation_seeds = {seeds}\n" + text


def test_seed_list_forms(tmp_path):
    # listed seeds keep their order; the paper profile needs 50 episodes, so at least 50 seeds
    listed = [5, 3, 9] + list(range(100, 150))
    card = load_card_file(_write(tmp_path, _with_seed_list(str(listed)), "listed"))
    assert card.evaluation_seeds == tuple(listed)
    with pytest.raises(ValueError, match=r"the paper profile needs 50 evaluation episodes, more than the 3 evaluation seeds"):
        load_card_file(_write(tmp_path, _with_seed_list("[5, 3, 9]"), "few"))
    with pytest.raises(ValueError, match=r"evaluation_seeds repeats seed\(s\) \[5\]"):
        load_card_file(_write(tmp_path, _with_seed_list("[5, 3, 5]"), "dup"))
    with pytest.raises(ValueError, match=r"evaluation_seeds must hold integers >= 0, got -3"):
        load_card_file(_write(tmp_path, _with_seed_list("[5, -3]"), "neg"))
    with pytest.raises(ValueError, match=r"evaluation_seeds must not be empty"):
        load_card_file(_write(tmp_path, _with_seed_list("[]"), "empty"))
    with pytest.raises(ValueError, match=r"evaluation_seeds must be a list of seeds or a table"):
        load_card_file(_write(tmp_path, _with_seed_list("'0..9'"), "text"))


def test_a_valid_extra_condition_is_kept(tmp_path):
    text = PEG_CARD.read_text() + "\n[conditions.blocking]\nfixture = 'blocking'\nuncertainty = {sigma_along_m = 0.0, sigma_across_m = 0.0}\n"
    card = load_card_file(_write(tmp_path, text, "with_blocking"))
    assert list(card.conditions) == ["none", "suboptimal", "optimal", "removed", "removed_field", "blocking"]
    assert card.condition_kwargs("blocking")["uncertainty"] == {"sigma_along_m": 0.0, "sigma_across_m": 0.0}


def test_a_first_version_carries_only_v0(tmp_path):
    text = (PEG_CARD.parent / "wrench.toml").read_text() + '\n[carried_results]\n"FixtureWrench-v1" = ["sparse"]\n'
    with pytest.raises(ValueError, match=r"'FixtureWrench-v1' is not an earlier version of FixtureWrench-v1 \(one of FixtureWrench-v0\)"):
        load_card_file(_write(tmp_path, text))


@pytest.mark.parametrize("name", ["peg_insertion", "shallow_insertion", "wrench"])
def test_cards_show_lists_the_three_seed_ranges(name):
    from fixture_bench.cards import format_card

    text = format_card(load_card(name))
    assert "  evaluation seeds: 500 (10000..10499)\n" in text
    assert "  validation seeds: 500 (20000..20499)\n" in text
    assert "  training reset seeds: 1073741824 (1073741824..2147483647)\n" in text


# --------------------------------------------------------------------------------------------- #
# [negative_control]: a task whose fixture does not funnel, with the page that explains it
# --------------------------------------------------------------------------------------------- #
SHALLOW_PAGE = "docs/tasks/shallow_insertion.md"
SHALLOW_ANCHOR = "no-funnel-under-compliant-control-explained"


def _negative_control(reason: str = '"no funnel"', docs: str = f'"{SHALLOW_PAGE}#{SHALLOW_ANCHOR}"', extra: str = "") -> str:
    return PEG_CARD.read_text() + f"\n[negative_control]\nreason = {reason}\ndocs = {docs}\n{extra}"


BAD_NEGATIVE_CONTROLS = {
    "not a table": (_insert_top('negative_control = "yes"')(PEG_CARD.read_text()),
                    r"\[negative_control\] must be a table with reason, docs, got 'yes'"),
    "missing docs": (PEG_CARD.read_text() + '\n[negative_control]\nreason = "no funnel"\n',
                     r"\[negative_control\]: missing key\(s\) \['docs'\]"),
    "unknown key": (_negative_control(extra='link = "x"\n'), r"\[negative_control\]: unknown key\(s\) \['link'\]; allowed: reason, docs"),
    "empty reason": (_negative_control(reason='""'), r"\[negative_control\] reason must be a non-empty string, got ''"),
    "reason a number": (_negative_control(reason="3"), r"\[negative_control\] reason must be a non-empty string, got 3"),
    "reason over two lines": (_negative_control(reason='"no funnel\\nat all"'),
                              r"reason='no funnel\\nat all' must be one line"),
    "docs a list": (_negative_control(docs=f'["{SHALLOW_PAGE}"]'), r"\[negative_control\] docs must be a non-empty string, got \["),
    "absolute path": (_negative_control(docs='"/work/docs/cards.md"'),
                      r"docs='/work/docs/cards.md' is not a repository-relative path of a markdown page"),
    "url": (_negative_control(docs='"https://example.org/page.md"'), r"docs='https://example.org/page.md' is not a repository-relative path"),
    "dot-dot": (_negative_control(docs='"docs/../README.md"'), r"docs='docs/../README.md' is not a repository-relative path"),
    "backslash": (_negative_control(docs="'docs\\tasks\\wrench.md'"), r"is not a repository-relative path .*no absolute path, URL, backslash or '\.\.'"),
    "not markdown": (_negative_control(docs='"tasks/peg_insertion.toml"'), r"docs='tasks/peg_insertion.toml' is not a repository-relative path of a markdown page"),
    "missing page": (_negative_control(docs='"docs/nowhere.md"'), r"docs='docs/nowhere.md': no file docs/nowhere.md in the repository"),
    "empty anchor": (_negative_control(docs='"docs/cards.md#"'), r"docs='docs/cards.md#' has an empty anchor"),
    "missing anchor": (_negative_control(docs=f'"{SHALLOW_PAGE}#no-such-heading"'),
                       rf"{SHALLOW_PAGE} has no heading with the anchor 'no-such-heading'; its anchors: .*{SHALLOW_ANCHOR}"),
}


@pytest.mark.parametrize("case", list(BAD_NEGATIVE_CONTROLS), ids=list(BAD_NEGATIVE_CONTROLS))
def test_a_bad_negative_control_names_the_value_and_what_is_allowed(tmp_path, case):
    text, message = BAD_NEGATIVE_CONTROLS[case]
    path = _write(tmp_path, text)
    with pytest.raises(ValueError, match=message) as err:
        load_card_file(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("docs, page, anchor", [
    (f"{SHALLOW_PAGE}#{SHALLOW_ANCHOR}", SHALLOW_PAGE, SHALLOW_ANCHOR),
    ("docs/cards.md", "docs/cards.md", None),
    ("README.md", "README.md", None),
], ids=["page-and-anchor", "page-only", "top-level-page"])
def test_a_valid_negative_control_is_kept(tmp_path, docs, page, anchor):
    card = load_card_file(_write(tmp_path, _negative_control(docs=f'"{docs}"'), "marked"))
    nc = card.negative_control
    assert (nc.reason, nc.docs, nc.page, nc.anchor) == ("no funnel", docs, page, anchor)
    assert nc.as_dict() == {"reason": "no funnel", "docs": docs}
    assert load_card("peg_insertion").negative_control is None  # no table: no label


def test_the_shallow_insertion_ships_as_a_negative_control():
    # its page and anchor exist in this checkout (load_card checks them), so the installed copy's unchecked link holds
    from fixture_bench.cards import format_card

    card = load_card("shallow_insertion")
    assert card.negative_control is not None and card.negative_control.docs == f"{SHALLOW_PAGE}#{SHALLOW_ANCHOR}"
    assert "\n" not in card.negative_control.reason
    assert f"  negative control: {card.negative_control.reason} ({SHALLOW_PAGE}#{SHALLOW_ANCHOR})" in format_card(card)


@pytest.mark.parametrize("page_dir, link", [
    ("leaderboards", f"../{SHALLOW_PAGE}#{SHALLOW_ANCHOR}"),
    ("leaderboards/experiments/shallow_face_pinch", f"../../../{SHALLOW_PAGE}#{SHALLOW_ANCHOR}"),
    (".", f"{SHALLOW_PAGE}#{SHALLOW_ANCHOR}"),
], ids=["leaderboards", "an-experiment-folder", "repository-root"])
def test_the_link_is_relative_to_the_generated_page(page_dir, link):
    assert load_card("shallow_insertion").negative_control.link_from(page_dir) == link


def test_docs_links_are_checked_inside_the_checkout_only(tmp_path):
    from fixture_bench.cards import check_docs_link, checkout_has_docs

    outside = tmp_path / "outside.md"
    outside.write_text("# Out\n")
    repo = tmp_path / "repo"
    (repo / "docs").mkdir(parents=True)
    (repo / "tasks").mkdir()
    (repo / "docs" / "away.md").symlink_to(outside)
    assert checkout_has_docs(repo)
    with pytest.raises(ValueError, match=r"x docs='docs/away.md' leads out of the repository"):
        check_docs_link("docs/away.md", "x docs", repo)
    # an installed copy ships no docs/: only the form was checked, the page is not looked for
    installed = tmp_path / "site"
    installed.mkdir()
    assert not checkout_has_docs(installed)
    check_docs_link("docs/nowhere.md#gone", "x docs", installed)


@pytest.mark.parametrize("text, anchors", [
    ("# Kim & Seo's release under a face pinch (issue 32, section 3): pre-registration",
     ("kim--seos-release-under-a-face-pinch-issue-32-section-3-pre-registration",)),
    ("### Robustness under the mode (1,000 random-action episodes)", ("robustness-under-the-mode-1000-random-action-episodes",)),
    ("## No funnel under compliant control, explained", ("no-funnel-under-compliant-control-explained",)),
    ("## a — b\n## a — b\n## a — b", ("a--b", "a--b-1", "a--b-2")),
    ("## `code` and [a link](x.md) ##", ("code-and-a-link",)),
    ("```\n# not a heading\n```\n#not-one-either\n## Real", ("real",)),
], ids=["ampersand-apostrophe", "digits-comma", "the-shallow-anchor", "repeated", "code-link-closing-hashes", "fence-and-no-space"])
def test_markdown_anchors_are_githubs(text, anchors):
    from fixture_bench.cards import markdown_anchors

    assert markdown_anchors(text) == anchors
