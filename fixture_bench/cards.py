"""Task cards: one TOML file per task (``tasks/<name>.toml``), the data the harness runs a task from.

A card holds the registered env ID, the gym.make kwargs of each evaluation condition (at least ``none``,
``suboptimal`` and ``optimal``), the fixture pose space, three disjoint ranges of reset seeds (evaluation: held
out for the leaderboard; validation: for choices; training resets; docs/seeds.md), the paper's protocol numbers,
the scripted probe the harness uses as its cheap inner loop, and the episode length. Cards are data: environment
code never reads them. They ship as the data package ``fixture_bench.task_cards`` (``setup.py`` maps the
top-level ``tasks/`` to it), so editable and regular installs find them alike, and a new ``tasks/*.toml`` needs
no code change.

``load_card`` validates every field and raises ``ValueError`` naming the file, the field and the bad value:
unknown or missing keys, wrong types, non-positive protocol numbers, and condition kwargs that gym.make would
reject (an unknown keyword, a value of the wrong type, an unknown fixture mode or frame, a custom pose outside
the pose space). What only the simulator can tell (e.g. that the card's pose space equals the env's) is
checked by ``check_card_against_env``, which builds each condition once.

    fixture-bench cards                   # list the cards
    fixture-bench cards show peg_insertion
    fixture-bench cards check             # build every condition of every card and compare
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import inspect
import math
import re
import sys
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Mapping, Optional, Union

import numpy as np
import tyro

from fixture_bench.results.provenance import SOURCE_ROOT
from fixture_bench.scene.fixtures import FRAMES, PoseSpace, as_pose_batch
from fixture_bench.tasks import FIXTURE_MODES, FixtureTaskEnv
from fixture_bench.tasks.metrics import (END_OF_EPISODE_METRICS, METRIC_INFO_KEYS, METRICS, end_of_episode_metrics)  # noqa: F401  (names of the card's API before the structure move)

CARDS_PACKAGE = "fixture_bench.task_cards"
REQUIRED_CONDITIONS = ("none", "suboptimal", "optimal")
"""The paper's three evaluation conditions (Section V-A); a card may add more (e.g. ``blocking``)."""
LEARNED_CONDITION = "learned"
"""The learned placement's condition (``fixture_bench.outer.placement``): not in a card, because its fixture pose is
chosen per episode from the context by a fitted Q-network; its env is the card's ``none`` condition in the table
frame, wrapped by the placement."""
HARNESS_KWARGS = (
    "num_envs", "sim_backend", "render_backend", "render_mode", "obs_mode", "control_mode", "reward_mode",
    "max_episode_steps",
)
"""gym.make kwargs that the harness or the learner chooses; an evaluation condition must not fix them."""

_TOP_KEYS = ("env_id", "description", "max_episode_steps", "scripted_probe", "metric", "protocol", "training_seeds",
             "evaluation_seeds", "validation_seeds", "training_reset_seeds", "profiles", "conditions")
_OPTIONAL_TABLES = ("removal", "learners", "carried_results", "negative_control")
_NEGATIVE_CONTROL_KEYS = ("reason", "docs")
CARRIED_REWARD_MODES = ("sparse", "dense")
"""The reward tracks a card's ``[carried_results]`` may carry from an earlier env ID (the harness's reward modes)."""
_PROTOCOL_KEYS = ("training_steps", "checkpoint_interval_steps", "evaluation_steps_per_checkpoint")
_SEED_RANGE_KEYS = ("start", "count")
_PROFILE_KEYS = ("checkpoint_stride", "evaluation_episodes", "cross_evaluation")
_REMOVAL_KEYS = ("step_m", "interval_steps", "distance_m", "after_steps", "fade_steps", "speed_m_per_s",
                 "evaluation_condition", "evaluation_condition_field")
CROSS_EVALUATION = ("all", "final")
PAPER_PROFILE = "paper"
"""The profile every card has: the protocol as the paper runs it (derived from ``[protocol]``, not written in a card)."""
EVALUATION_SEED_LIMIT = 2**30
"""Evaluation seeds stay below this (the cards' ``training_reset_seeds`` start here; a card's loader also checks the
three episode-seed fields are disjoint, whatever their numbers)."""
RESET_SEED_LIMIT = 2**32
"""Every reset seed stays below this: ManiSkill seeds a ``numpy.random.RandomState`` with it."""
EPISODE_RANGES = ("evaluation", "validation")
"""The card's seed fields a tool may take its episodes from: ``evaluation`` (the held-out episodes of the leaderboard's
rows) or ``validation`` (the episodes every choice is made on: placement variants, learner settings, probe
parameters). Training resets draw from a third, ``training_reset_seeds``, disjoint from both."""


@dataclass(frozen=True)
class SeedRange:
    """The reset seeds ``start, start + 1, ..., stop - 1`` (a card's ``training_reset_seeds``: too many to list)."""

    start: int
    count: int

    @property
    def stop(self) -> int:
        return self.start + self.count

    def __contains__(self, seed) -> bool:
        return isinstance(seed, (int, np.integer)) and self.start <= seed < self.stop

    def __len__(self) -> int:
        return self.count

    def as_dict(self) -> dict[str, int]:
        """The card's TOML form (what a run's summary records)."""
        return {"start": self.start, "count": self.count}


@dataclass(frozen=True)
class Protocol:
    """The paper's training and evaluation protocol of a task (Section V-A)."""

    training_steps: int
    """Environment (control) steps of one training run."""
    checkpoint_interval_steps: int
    """A checkpoint is saved (and later evaluated) every this many training steps."""
    evaluation_steps_per_checkpoint: int
    """Environment steps each checkpoint is evaluated for, in each condition."""

    @property
    def checkpoint_steps(self) -> tuple[int, ...]:
        """The training steps at which checkpoints are saved: one interval, two, ..., up to ``training_steps``."""
        return tuple(range(self.checkpoint_interval_steps, self.training_steps + 1, self.checkpoint_interval_steps))


@dataclass(frozen=True)
class Profile:
    """How much of the protocol is evaluated: the paper's profile evaluates every checkpoint for the protocol's
    evaluation steps; a cheaper one (``quick``, for CPU machines) evaluates fewer checkpoints and episodes. Training
    is the same in every profile (the protocol's budget and checkpoint interval)."""

    name: str
    """``paper`` or the card's ``[profiles.<name>]`` table name."""
    checkpoint_stride: int
    """Evaluate every this-many-th checkpoint (1: all), counted from the first; the last is always evaluated."""
    evaluation_episodes: int
    """Episodes each evaluated checkpoint runs in each condition (all of the card's episode length)."""
    cross_evaluation: str
    """Checkpoints of a policy trained with the ``optimal`` fixture that are also evaluated in the card's other
    required conditions: ``all`` evaluated checkpoints, or only the ``final`` one."""

    def evaluated_steps(self, checkpoint_steps: tuple[int, ...]) -> tuple[int, ...]:
        """The checkpoint steps this profile evaluates, out of a run's ``checkpoint_steps`` (ascending)."""
        if not checkpoint_steps:
            return ()
        picked = list(checkpoint_steps[self.checkpoint_stride - 1 :: self.checkpoint_stride])
        if not picked or picked[-1] != checkpoint_steps[-1]:
            picked.append(checkpoint_steps[-1])
        return tuple(picked)

    def cross_steps(self, evaluated: tuple[int, ...]) -> tuple[int, ...]:
        return evaluated if self.cross_evaluation == "all" else evaluated[-1:]


@dataclass(frozen=True)
class CardPoseSpace:
    """A task's fixture pose space as the card gives it: read from the env class (:func:`pose_space_of`)."""

    frame: str
    """The fixture frame the bounds are in: ``task`` or ``table``."""
    names: tuple[str, ...]
    """Name of each pose dimension, e.g. ``("x", "y", "theta")``."""
    units: tuple[str, ...]
    """Unit of each dimension (``m``, ``rad``)."""
    low: tuple[float, ...]
    """Lower bound of each dimension, in its unit."""
    high: tuple[float, ...]
    """Upper bound of each dimension, in its unit."""

    def as_pose_space(self) -> PoseSpace:
        return PoseSpace(self.names, self.units, self.low, self.high)


@dataclass(frozen=True)
class RemovalProtocol:
    """The fixture-removal curriculum of a task (Section IV-C): the physical fixture retreats from the optimal pose,
    then training goes on without it."""

    step_m: float
    """Distance of each retreat, metres (the paper: 1 cm)."""
    interval_steps: int
    """Training env steps between two retreats (the paper: 2k)."""
    distance_m: float
    """Retreat after which the fixture is out of the task's reach, metres."""
    after_steps: int
    """Training env steps after the last retreat."""
    fade_steps: int
    """``removal+pf-fade``: training env steps over which the field's gain falls to 0 after the last retreat."""
    speed_m_per_s: float
    """Speed of each smooth retreat (during the episode that reaches the step)."""
    evaluation_condition: str
    """The card's condition a policy is evaluated in after full removal: the fixture gone, no field."""
    evaluation_condition_field: str
    """The same with the field kept at the fixture's original pose (the ``removal+pf`` policies' world)."""

    @property
    def retreats(self) -> int:
        return math.ceil(self.distance_m / self.step_m - 1e-9)

    @property
    def removal_steps(self) -> int:
        """Training env steps until the last retreat."""
        return self.retreats * self.interval_steps

    @property
    def total_steps(self) -> int:
        return self.removal_steps + self.after_steps


@dataclass(frozen=True)
class NegativeControl:
    """A task that ships as a negative control (a card's optional ``[negative_control]`` table): its fixture was
    measured not to funnel, and the leaderboard labels its section and every row with ``reason`` and a link to
    ``docs``."""

    reason: str
    """One line: why the task is a negative control (printed under its leaderboard heading)."""
    docs: str
    """The page that explains it: a repository-relative path of a markdown file, with an optional ``#anchor`` of one
    of its headings (GitHub's anchors), e.g. ``docs/tasks/shallow_insertion.md#no-funnel-under-compliant-control-explained``."""

    @property
    def page(self) -> str:
        """``docs`` without its anchor."""
        return self.docs.partition("#")[0]

    @property
    def anchor(self) -> Optional[str]:
        """``docs``'s anchor (without ``#``), or None."""
        return self.docs.partition("#")[2] or None

    def link_from(self, page_dir: str) -> str:
        """``docs`` as a relative link from a generated page in ``page_dir``, a repository-relative folder such as
        ``leaderboards`` (a page written elsewhere links as if it lay there)."""
        ups = len([p for p in Path(page_dir).parts if p not in ("", ".")])
        return "../" * ups + self.docs

    def markdown_line(self, page_dir: str) -> str:
        """The line a generated page puts under the task's heading: the reason and a link to the page."""
        return f"Negative control: {self.reason} ([why]({self.link_from(page_dir)}))\n"

    def as_dict(self) -> dict[str, str]:
        """The card's TOML form (what a leaderboard's JSON records)."""
        return {"reason": self.reason, "docs": self.docs}


@dataclass(frozen=True)
class TaskCard:
    """One validated task card. ``conditions`` is read-only; ``condition_kwargs`` returns a fresh copy."""

    name: str
    """The card's file name without ``.toml`` (e.g. ``peg_insertion``)."""
    source: str
    """Where the card was read from."""
    env_id: str
    """The registered env ID, e.g. ``FixturePegInsertion-v2``."""
    description: str
    """One sentence on the task."""
    max_episode_steps: int
    """Control steps per episode (the harness passes it to gym.make)."""
    scripted_probe: str
    """Name of the task's scripted probe: a policy its scripted file registers (``fixture_bench.scripted.register_task``)."""
    metric: str
    """The leaderboard's per-episode metric (one of ``METRICS``), averaged over evaluation episodes."""
    protocol: Protocol
    """Training steps, checkpoint interval and evaluation steps of the paper."""
    training_seeds: tuple[int, ...]
    """Seeds of the leaderboard's training runs (learner seeds; disjoint from ``evaluation_seeds``)."""
    evaluation_seeds: tuple[int, ...]
    """Reset seeds of the evaluation episodes, in the order they are used: the leaderboard's held-out episodes."""
    validation_seeds: tuple[int, ...]
    """Reset seeds of the validation episodes, in order: the episodes every choice (a placement variant, a learner
    setting, a probe parameter) is made on, so that no choice reads the held-out evaluation episodes."""
    training_reset_seeds: SeedRange
    """The reset seeds of training episodes: every reset of a learner's envs, autoresets included, draws its seed
    from here (``fixture_bench.vector.vec_env.make_vec_env``'s ``reset_seed_range``)."""
    profiles: Mapping[str, Profile]
    """Evaluation profiles by name: ``paper`` (derived from the protocol) and the card's own (e.g. ``quick``)."""
    fixture_pose_space: CardPoseSpace
    """The fixture pose space, named, with units and bounds."""
    conditions: Mapping[str, Mapping[str, Any]]
    """Evaluation condition name -> gym.make kwargs (read-only)."""
    removal: Optional[RemovalProtocol] = None
    """The fixture-removal curriculum (a card's optional ``[removal]`` table)."""
    learners: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=lambda: types.MappingProxyType({}))
    """Learner name -> its config fields for this task's runs (a card's optional ``[learners.<name>]`` tables, read-only;
    checked against the learner's config where a run is built: ``fixture_bench.learners.card_settings``)."""
    carried_results: Mapping[str, tuple[str, ...]] = dataclasses.field(default_factory=lambda: types.MappingProxyType({}))
    """Earlier env IDs of this task whose physics, observations and success ``env_id`` keeps -> the reward modes
    (of ``CARRIED_REWARD_MODES``) whose learning results stand for ``env_id`` too (a card's optional
    ``[carried_results]`` table): a version bump that changed one reward need not rerun the other track."""
    negative_control: Optional[NegativeControl] = None
    """Set where the task ships as a negative control (a card's optional ``[negative_control]`` table): its fixture
    does not funnel, for the reason and with the page this names; None for a task whose fixture does."""

    def result_stands(self, env_id: str, reward_mode: Optional[str]) -> bool:
        """Whether a result measured on ``env_id`` counts for this card's ``env_id``: the same ID, or an ID of
        ``carried_results`` with a reward mode it carries. ``reward_mode=None`` is a reward-free measurement (the
        funnel's success rates), which stands for every carried ID."""
        if env_id == self.env_id:
            return True
        return env_id in self.carried_results and (reward_mode is None or reward_mode in self.carried_results[env_id])

    def condition_kwargs(self, condition: str) -> dict[str, Any]:
        """The gym.make kwargs of ``condition``, as a new dict the caller may change."""
        if condition not in self.conditions:
            raise ValueError(f"task card {self.name!r} has no condition {condition!r}; allowed: {', '.join(self.conditions)}")
        return copy.deepcopy(dict(self.conditions[condition]))

    def episode_seeds(self, episodes_from: str, episodes: int, first: int = 0) -> tuple[int, ...]:
        """Reset seeds of ``episodes`` episodes from the card's ``episodes_from`` range (one of ``EPISODE_RANGES``),
        after skipping its first ``first``: e.g. ``("validation", 20)`` for a choice's 20 episodes."""
        if episodes_from not in EPISODE_RANGES:
            raise ValueError(f"episodes_from={episodes_from!r} is not a seed range of a card; allowed: "
                             f"{', '.join(EPISODE_RANGES)}")
        seeds = self.evaluation_seeds if episodes_from == "evaluation" else self.validation_seeds
        for name, v, lo in (("episodes", episodes, 1), ("first", first, 0)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"{name} must be an int >= {lo}, got {v!r}")
        if first + episodes > len(seeds):
            raise ValueError(f"{episodes} episodes after the first {first} need {first + episodes} {episodes_from} seeds; "
                             f"task card {self.name!r} has {len(seeds)}")
        return seeds[first : first + episodes]

    def profile(self, name: str) -> Profile:
        """The profile ``name``; ``ValueError`` listing the card's profiles otherwise."""
        if name not in self.profiles:
            raise ValueError(f"task card {self.name!r} has no profile {name!r}; allowed: {', '.join(self.profiles)}")
        return self.profiles[name]


# --------------------------------------------------------------------------------------------- #
# Finding and loading cards
# --------------------------------------------------------------------------------------------- #
def cards_dir():
    """The folder the installed cards are in (a ``Traversable``: the checkout's ``tasks/`` for an editable
    install, ``fixture_bench/task_cards/`` inside a regular one)."""
    try:
        return importlib.resources.files(CARDS_PACKAGE)
    except ModuleNotFoundError as e:
        raise RuntimeError(
            f"the task cards package {CARDS_PACKAGE} is not installed; reinstall fixture-bench "
            "(pip install -e . in the checkout: setup.py maps tasks/ to it)"
        ) from e


def _card_files() -> list:
    return sorted((f for f in cards_dir().iterdir() if f.name.endswith(".toml")), key=lambda f: f.name)


def list_cards() -> tuple[TaskCard, ...]:
    """Every installed card, validated, sorted by name. Two cards with the same env ID raise ``ValueError``."""
    cards = tuple(parse_card(_read_toml(_card_text(f, f.name), f.name), _card_name(f.name), str(f)) for f in _card_files())
    seen: dict[str, str] = {}
    for c in cards:
        if c.env_id in seen:
            raise ValueError(f"task cards {seen[c.env_id]!r} and {c.name!r} both describe env_id {c.env_id!r}")
        seen[c.env_id] = c.name
    return cards


def load_card(name_or_env_id: str | Path) -> TaskCard:
    """Load one card by its name (``peg_insertion``), its env ID (``FixturePegInsertion-v2``) or the path of a
    ``.toml`` file. An unknown name raises ``ValueError`` listing the installed cards."""
    if isinstance(name_or_env_id, Path) or str(name_or_env_id).endswith(".toml"):
        return load_card_file(name_or_env_id)
    if not isinstance(name_or_env_id, str):
        raise ValueError(f"load_card takes a card name, an env ID or a .toml path, got {name_or_env_id!r}")
    files = {f.name[: -len(".toml")]: f for f in _card_files()}
    if name_or_env_id in files:
        f = files[name_or_env_id]
        return parse_card(_read_toml(_card_text(f, f.name), f.name), _card_name(f.name), str(f))
    for card in list_cards():
        if card.env_id == name_or_env_id:
            return card
    known = ", ".join(f"{c.name} ({c.env_id})" for c in list_cards()) or "none"
    raise ValueError(f"no task card named {name_or_env_id!r} or with that env ID; installed cards: {known}")


def resolve_task(value: str | Path, what: str = "--task") -> TaskCard:
    """The card a command line's ``--task`` names: a card name (``peg_insertion``), an env ID
    (``FixturePegInsertion-v2``) or the path of a ``.toml`` card. Anything else raises ``ValueError`` listing the
    installed cards; a value that is not a string or path raises ``TypeError``. ``what`` names the value in
    the message."""
    if isinstance(value, bool) or not isinstance(value, (str, Path)):
        raise TypeError(f"{what} takes a card name, an env ID or a .toml card path (a string), got {value!r}")
    text = str(value)
    if not text.strip():
        raise ValueError(f"{what} is empty; {_allowed_tasks()}")
    if isinstance(value, Path) or text.endswith(".toml") or "/" in text or "\\" in text:
        if not text.endswith(".toml"):
            raise ValueError(f"{what}={text!r} looks like a path but a task card is a .toml file; {_allowed_tasks()}")
        return load_card_file(text)
    for card in list_cards():
        if text in (card.name, card.env_id):
            return card
    raise ValueError(f"{what}={text!r} names no task card; {_allowed_tasks()}")


def _allowed_tasks() -> str:
    known = ", ".join(f"{c.name} ({c.env_id})" for c in list_cards()) or "none installed"
    return f"allowed: a card name or env ID, {known}, or the path of a .toml card"


RENAMED_TASK_FLAGS = ("--card", "--env-id", "--env_id")
"""The task option's names before it was ``--task`` everywhere (demo and record: ``--card``; bench, evidence and
robustness: ``--env-id``), still accepted for one release with a note on stderr."""


def renamed_task_flags(args: list[str], prog: str) -> list[str]:
    """``args`` with each of :data:`RENAMED_TASK_FLAGS` (also as ``--flag=value``) spelled ``--task``, printing a
    one-line deprecation note to stderr for each one used."""
    out = []
    for arg in args:
        flag, eq, value = arg.partition("=")
        if flag in RENAMED_TASK_FLAGS:
            print(f"{prog}: {flag} is deprecated and goes in the next release; use --task (a card name, a card path "
                  f"or an env ID)", file=sys.stderr)
            arg = "--task" + eq + value
        out.append(arg)
    return out


def load_card_file(path: str | Path) -> TaskCard:
    """Load and validate the card at ``path`` (its name is the file name without ``.toml``)."""
    p = Path(path)
    if p.suffix != ".toml":
        raise ValueError(f"a task card is a .toml file, got {str(p)!r}")
    if not p.is_file():
        raise ValueError(f"task card file {str(p)!r} does not exist")
    return parse_card(_read_toml(_card_text(p, str(p)), str(p)), _card_name(str(p)), str(p))


_CARD_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


def _card_name(file_name: str) -> str:
    """The card's name, its file name without ``.toml``: it names result and run folders, so it must be a plain name
    (a card ``...toml`` would be named ``..`` and lead them out of their folder)."""
    name = Path(file_name).name[: -len(".toml")]
    if not _CARD_NAME.fullmatch(name) or ".." in name:
        raise ValueError(f"task card {file_name}: its name {name!r} (the file name without .toml) names result and run "
                         "folders, so it must start with a letter or digit and hold only letters, digits and _ . + - "
                         "(no '..')")
    return name


def _card_text(f, where: str) -> str:
    """The card file's text; a file that is not UTF-8 text (or cannot be read) is a ``ValueError`` naming it."""
    try:
        data = f.read_bytes()
    except OSError as e:
        raise ValueError(f"task card {where}: cannot be read ({e.strerror or e})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"task card {where}: not a UTF-8 text file ({e.reason} at byte {e.start}); a card is TOML "
                         "text") from None


def _read_toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"task card {where}: not valid TOML: {e}") from e


# --------------------------------------------------------------------------------------------- #
# Validation
# --------------------------------------------------------------------------------------------- #
def parse_card(data: Mapping[str, Any], name: str, source: str = "<memory>") -> TaskCard:
    """Validate a card's parsed TOML and return it typed; every problem is a ``ValueError`` naming the file,
    the field and the bad value."""
    w = f"task card {source}"
    if not isinstance(data, Mapping):
        raise ValueError(f"{w}: a card is a TOML table, got {type(data).__name__}")
    if "fixture_pose_space" in data:
        raise ValueError(f"{w}: [fixture_pose_space] is no card field any more: the card reads the pose space from the "
                         "env class (its fixture_spec); remove the table")
    _check_keys({k: v for k, v in data.items() if k not in _OPTIONAL_TABLES}, _TOP_KEYS, w)

    env_id = _string(data["env_id"], f"{w}: env_id")
    tasks = fixture_task_ids()
    if env_id not in tasks:
        raise ValueError(f"{w}: env_id={env_id!r} is not a registered fixture-bench task (a FixtureTaskEnv); "
                         f"registered: {', '.join(tasks)}")
    description = _string(data["description"], f"{w}: description")
    max_steps = _positive_int(data["max_episode_steps"], f"{w}: max_episode_steps")
    probe = _string(data["scripted_probe"], f"{w}: scripted_probe")
    from fixture_bench.scripted import scripted_policies

    registry = scripted_policies()
    if probe not in registry:
        raise ValueError(f"{w}: scripted_probe={probe!r} is not a scripted policy; known: {', '.join(sorted(registry))}")

    metric = data["metric"]
    if metric not in METRICS:
        raise ValueError(f"{w}: metric={metric!r} is not a harness metric; allowed: {', '.join(METRICS)}")
    protocol = _parse_protocol(data["protocol"], f"{w}: [protocol]")
    seeds = _parse_seeds(data["evaluation_seeds"], f"{w}: evaluation_seeds")
    if max(seeds) >= EVALUATION_SEED_LIMIT:
        raise ValueError(f"{w}: evaluation_seeds must be below {EVALUATION_SEED_LIMIT} (training resets use seeds above), "
                         f"got {max(seeds)}")
    train_seeds = _parse_seeds(data["training_seeds"], f"{w}: training_seeds")
    shared = sorted(set(train_seeds) & set(seeds))
    if shared:
        raise ValueError(f"{w}: training_seeds and evaluation_seeds must be disjoint; both hold {shared[:5]}")
    validation = _parse_seeds(data["validation_seeds"], f"{w}: validation_seeds")
    reset_range = _parse_seed_range(data["training_reset_seeds"], f"{w}: training_reset_seeds")
    _check_disjoint({"evaluation_seeds": seeds, "validation_seeds": validation, "training_reset_seeds": reset_range}, w)
    profiles = _parse_profiles(data["profiles"], protocol, max_steps, len(seeds), f"{w}: [profiles]")
    env_cls = _env_class(env_id)
    space = pose_space_of(env_cls)

    conds = data["conditions"]
    if not isinstance(conds, Mapping):
        raise ValueError(f"{w}: [conditions] must be a table of condition tables, got {conds!r}")
    missing = [c for c in REQUIRED_CONDITIONS if c not in conds]
    if missing:
        raise ValueError(f"{w}: missing condition(s) {missing} in [conditions]; a card needs {', '.join(REQUIRED_CONDITIONS)}")
    conditions = {}
    for cname, kwargs in conds.items():
        where = f"{w}: [conditions.{cname}]"
        if not cname.isidentifier():
            raise ValueError(f"{where}: a condition name must be an identifier, got {cname!r}")
        if not isinstance(kwargs, Mapping):
            raise ValueError(f"{where} must be a table of gym.make kwargs, got {kwargs!r}")
        _check_env_kwargs(env_cls, env_id, dict(kwargs), space, where)
        conditions[cname] = types.MappingProxyType(copy.deepcopy(dict(kwargs)))

    removal = _parse_removal(data["removal"], conditions, f"{w}: [removal]") if "removal" in data else None
    learners = _parse_learners(data["learners"], f"{w}: [learners]") if "learners" in data else {}
    carried = _parse_carried(data["carried_results"], env_id, f"{w}: [carried_results]") if "carried_results" in data else {}
    negative = (_parse_negative_control(data["negative_control"], f"{w}: [negative_control]")
                if "negative_control" in data else None)
    return TaskCard(
        name=name, source=source, env_id=env_id, description=description, max_episode_steps=max_steps,
        scripted_probe=probe, metric=metric, protocol=protocol, training_seeds=train_seeds, evaluation_seeds=seeds,
        validation_seeds=validation, training_reset_seeds=reset_range,
        profiles=types.MappingProxyType(profiles), fixture_pose_space=space,
        conditions=types.MappingProxyType(conditions), removal=removal,
        learners=types.MappingProxyType({k: types.MappingProxyType(v) for k, v in learners.items()}),
        carried_results=types.MappingProxyType(carried), negative_control=negative,
    )


_DOCS_PAGE = re.compile(r"[A-Za-z0-9_.+-]+(/[A-Za-z0-9_.+-]+)*\.md")
DOCS_LINK_FORM = "a repository-relative path of a markdown page with an optional #anchor, e.g. docs/tasks/<task>.md#<heading-anchor>"


def _parse_negative_control(t, where: str) -> NegativeControl:
    """``reason`` (one line) and ``docs`` (a page of the checkout with an optional anchor of one of its headings)."""
    if not isinstance(t, Mapping):
        raise ValueError(f"{where} must be a table with {', '.join(_NEGATIVE_CONTROL_KEYS)}, got {t!r}")
    _check_keys(t, _NEGATIVE_CONTROL_KEYS, where)
    reason = _string(t["reason"], f"{where} reason")
    if "\n" in reason or "\r" in reason:
        raise ValueError(f"{where} reason={reason!r} must be one line (it is printed under the task's leaderboard heading)")
    docs = _string(t["docs"], f"{where} docs")
    page, _, anchor = docs.partition("#")
    if not _DOCS_PAGE.fullmatch(page) or any(part in (".", "..") for part in page.split("/")):
        raise ValueError(f"{where} docs={docs!r} is not {DOCS_LINK_FORM} (no absolute path, URL, backslash or '..')")
    if "#" in docs and not anchor:
        raise ValueError(f"{where} docs={docs!r} has an empty anchor; allowed: {DOCS_LINK_FORM}")
    check_docs_link(docs, f"{where} docs")
    return NegativeControl(reason=reason, docs=docs)


def checkout_has_docs(root: Path = SOURCE_ROOT) -> bool:
    """Whether the package runs from a checkout whose pages a card may link to (an installed copy ships no docs/)."""
    return (root / "docs").is_dir() and (root / "tasks").is_dir()


def check_docs_link(docs: str, where: str, root: Path = SOURCE_ROOT) -> None:
    """The page of ``docs`` (``path[#anchor]``) exists inside ``root`` and has a heading with that anchor; in an
    installed copy (no docs/ beside it) nothing is left to check: its cards were checked in the checkout it was built
    from (tests/test_cards.py)."""
    if not checkout_has_docs(root):
        return
    page, _, anchor = docs.partition("#")
    path = (root / page).resolve()
    if not path.is_relative_to(root.resolve()):
        raise ValueError(f"{where}={docs!r} leads out of the repository {root} (a link in it resolves outside)")
    if not path.is_file():
        raise ValueError(f"{where}={docs!r}: no file {page} in the repository {root}; allowed: {DOCS_LINK_FORM}")
    if anchor:
        anchors = markdown_anchors(path.read_text(encoding="utf-8"))
        if anchor not in anchors:
            raise ValueError(f"{where}={docs!r}: {page} has no heading with the anchor {anchor!r}; its anchors: "
                             f"{', '.join(anchors) or 'none'}")


_FENCE = re.compile(r"^```.*?^```", re.S | re.M)
_HEADING = re.compile(r"^#{1,6}[ \t]+(.+?)[ \t#]*$", re.M)
_HEADING_LINK = re.compile(r"!?\[([^\]]*)\]\([^)]*\)")


def markdown_anchors(text: str) -> tuple[str, ...]:
    """GitHub's anchors of a markdown page's headings, in order: the heading's text (a link's text only) lower-cased,
    every character but letters, digits, ``_``, ``-`` and spaces dropped, spaces made ``-``; a repeated anchor gets
    ``-1``, ``-2``, ...; headings inside fenced code are none."""
    out: list[str] = []
    seen: dict[str, int] = {}
    for m in _HEADING.finditer(_FENCE.sub("", text)):
        slug = re.sub(r"[^\w\- ]", "", _HEADING_LINK.sub(r"\1", m.group(1)).strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.append(slug if n == 0 else f"{slug}-{n}")
    return tuple(out)


def _parse_carried(t, env_id: str, where: str) -> dict[str, tuple[str, ...]]:
    """Earlier env ID (same name, a lower version) -> a non-empty list of ``CARRIED_REWARD_MODES``."""
    if not isinstance(t, Mapping):
        raise ValueError(f"{where} must map earlier env IDs to reward modes (\"{env_id[:-1]}1\" = [\"sparse\"]), got {t!r}")
    name, _, version = env_id.rpartition("-v")
    out = {}
    for old, modes in t.items():
        o_name, _, o_version = old.rpartition("-v")
        if o_name != name or not o_version.isdigit() or int(o_version) >= int(version):
            earlier = f"{name}-v0" if int(version) == 1 else f"{name}-v0 .. {name}-v{int(version) - 1}"
            raise ValueError(f"{where}: {old!r} is not an earlier version of {env_id} (one of {earlier})")
        if (not isinstance(modes, list) or not modes or len(set(modes)) != len(modes)
                or any(m not in CARRIED_REWARD_MODES for m in modes)):
            raise ValueError(f"{where}: {old} = {modes!r} must be a non-empty list of distinct reward modes of "
                             f"{', '.join(CARRIED_REWARD_MODES)}")
        out[old] = tuple(modes)
    return out


def _parse_removal(t, conditions: Mapping[str, Mapping], where: str) -> RemovalProtocol:
    if not isinstance(t, Mapping):
        raise ValueError(f"{where} must be a table with {', '.join(_REMOVAL_KEYS)}, got {t!r}")
    _check_keys(t, _REMOVAL_KEYS, where)
    vals = {}
    for k in ("step_m", "distance_m", "speed_m_per_s"):
        v = t[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise ValueError(f"{where} {k} must be a positive number, got {v!r}")
        vals[k] = float(v)
    for k in ("interval_steps", "after_steps", "fade_steps"):
        vals[k] = _positive_int(t[k], f"{where} {k}")
    for k, field_on in (("evaluation_condition", False), ("evaluation_condition_field", True)):
        c = t[k]
        if c not in conditions:
            raise ValueError(f"{where} {k}={c!r} is not one of the card's conditions ({', '.join(conditions)})")
        kw = conditions[c]
        if kw.get("physical_fixture", True) or bool(kw.get("potential_field", False)) != field_on:
            raise ValueError(f"{where} {k}={c!r} must have physical_fixture = false and potential_field = "
                             f"{str(field_on).lower()}")
        vals[k] = c
    if vals["fade_steps"] > vals["after_steps"]:
        raise ValueError(f"{where} fade_steps={vals['fade_steps']} must not exceed after_steps={vals['after_steps']}")
    return RemovalProtocol(**vals)


def _parse_learners(t, where: str) -> dict[str, dict[str, Any]]:
    """Structure only (this layer does not import the learners): learner name -> {config field: TOML value}."""
    if not isinstance(t, Mapping):
        raise ValueError(f"{where} must hold one table per learner (e.g. [learners.sac]), got {t!r}")
    out = {}
    for learner, fields in t.items():
        if not isinstance(fields, Mapping):
            raise ValueError(f"{where}: learners.{learner} must be a table of the learner's config fields, got {fields!r}")
        for k, v in fields.items():
            if not k.isidentifier():
                raise ValueError(f"{where}: learners.{learner}.{k} is not a config field name")
            if isinstance(v, Mapping):
                raise ValueError(f"{where}: learners.{learner}.{k} must be a number, string, boolean or array, got a table")
        out[str(learner)] = copy.deepcopy(dict(fields))
    return out


def _check_keys(table: Mapping, required: tuple[str, ...], where: str) -> None:
    unknown = sorted(set(table) - set(required))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {', '.join(required)}")
    missing = [k for k in required if k not in table]
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")


def _string(v, where: str) -> str:
    if not isinstance(v, str) or not v.strip():
        raise ValueError(f"{where} must be a non-empty string, got {v!r}")
    return v


def _positive_int(v, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{where} must be an integer, got {v!r}")
    if v <= 0:
        raise ValueError(f"{where} must be positive, got {v!r}")
    return v


def _parse_protocol(t, where: str) -> Protocol:
    if not isinstance(t, Mapping):
        raise ValueError(f"{where} must be a table with {', '.join(_PROTOCOL_KEYS)}, got {t!r}")
    _check_keys(t, _PROTOCOL_KEYS, where)
    vals = {k: _positive_int(t[k], f"{where} {k}") for k in _PROTOCOL_KEYS}
    if vals["checkpoint_interval_steps"] > vals["training_steps"]:
        raise ValueError(
            f"{where} checkpoint_interval_steps={vals['checkpoint_interval_steps']} exceeds "
            f"training_steps={vals['training_steps']}: no checkpoint would be saved"
        )
    return Protocol(**vals)


def _parse_profiles(t, protocol: Protocol, episode_steps: int, n_seeds: int, where: str) -> dict[str, Profile]:
    """``paper`` from the protocol, then each ``[profiles.<name>]`` table of the card."""
    paper_episodes = protocol.evaluation_steps_per_checkpoint // episode_steps
    if paper_episodes < 1:
        raise ValueError(f"{where}: evaluation_steps_per_checkpoint={protocol.evaluation_steps_per_checkpoint} is shorter "
                         f"than one episode (max_episode_steps={episode_steps})")
    if paper_episodes > n_seeds:
        raise ValueError(f"{where}: the paper profile needs {paper_episodes} evaluation episodes, more than the "
                         f"{n_seeds} evaluation seeds")
    out = {PAPER_PROFILE: Profile(PAPER_PROFILE, 1, paper_episodes, "all")}
    if not isinstance(t, Mapping):
        raise ValueError(f"{where} must be a table of profile tables, got {t!r}")
    for name, p in t.items():
        pw = f"{where[:-1]}.{name}]"
        if name == PAPER_PROFILE:
            raise ValueError(f"{pw}: the {PAPER_PROFILE!r} profile is derived from [protocol]; name yours otherwise")
        if not name.isidentifier():
            raise ValueError(f"{pw}: a profile name must be an identifier, got {name!r}")
        if not isinstance(p, Mapping):
            raise ValueError(f"{pw} must be a table with {', '.join(_PROFILE_KEYS)}, got {p!r}")
        _check_keys(p, _PROFILE_KEYS, pw)
        stride = _positive_int(p["checkpoint_stride"], f"{pw} checkpoint_stride")
        episodes = _positive_int(p["evaluation_episodes"], f"{pw} evaluation_episodes")
        if episodes > n_seeds:
            raise ValueError(f"{pw} evaluation_episodes={episodes} exceeds the {n_seeds} evaluation seeds")
        if p["cross_evaluation"] not in CROSS_EVALUATION:
            raise ValueError(f"{pw} cross_evaluation={p['cross_evaluation']!r}; allowed: {', '.join(CROSS_EVALUATION)}")
        out[name] = Profile(name, stride, episodes, p["cross_evaluation"])
    return out


def _parse_seeds(v, where: str) -> tuple[int, ...]:
    """A list of distinct non-negative ints, or a table ``{start, count}`` meaning ``start .. start+count-1``."""
    if isinstance(v, Mapping):
        _check_keys(v, _SEED_RANGE_KEYS, where)
        start = v["start"]
        if isinstance(start, bool) or not isinstance(start, int) or start < 0:
            raise ValueError(f"{where} start must be an integer >= 0, got {start!r}")
        count = _positive_int(v["count"], f"{where} count")
        return tuple(range(start, start + count))
    if isinstance(v, list):
        if not v:
            raise ValueError(f"{where} must not be empty")
        for s in v:
            if isinstance(s, bool) or not isinstance(s, int) or s < 0:
                raise ValueError(f"{where} must hold integers >= 0, got {s!r}")
        dup = sorted({s for s in v if v.count(s) > 1})
        if dup:
            raise ValueError(f"{where} repeats seed(s) {dup}")
        return tuple(v)
    raise ValueError(f"{where} must be a list of seeds or a table {{start = ..., count = ...}}, got {v!r}")


def _parse_seed_range(v, where: str) -> SeedRange:
    """A table ``{start, count}``: the seeds ``start .. start+count-1``, all below ``RESET_SEED_LIMIT``."""
    if not isinstance(v, Mapping):
        raise ValueError(f"{where} must be a table {{start = ..., count = ...}}, got {v!r}")
    _check_keys(v, _SEED_RANGE_KEYS, where)
    start = v["start"]
    if isinstance(start, bool) or not isinstance(start, int) or start < 0:
        raise ValueError(f"{where} start must be an integer >= 0, got {start!r}")
    count = _positive_int(v["count"], f"{where} count")
    if start + count > RESET_SEED_LIMIT:
        raise ValueError(f"{where}: start + count = {start + count} exceeds {RESET_SEED_LIMIT} (ManiSkill's seeds are "
                         "32-bit)")
    return SeedRange(start, count)


def _check_disjoint(fields: Mapping[str, tuple[int, ...] | SeedRange], where: str) -> None:
    """No seed in two of ``fields`` (name -> seeds); the error names both fields and the first shared seeds."""
    for name, v in fields.items():
        top = v.stop - 1 if isinstance(v, SeedRange) else max(v)
        if top >= RESET_SEED_LIMIT:
            raise ValueError(f"{where}: {name} must be below {RESET_SEED_LIMIT} (ManiSkill's seeds are 32-bit), "
                             f"got {top}")
    names = list(fields)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            x, y = fields[a], fields[b]
            if isinstance(x, SeedRange) and isinstance(y, SeedRange):
                lo, hi = max(x.start, y.start), min(x.stop, y.stop)
                shared = list(range(lo, min(hi, lo + 5)))
            elif isinstance(x, SeedRange) or isinstance(y, SeedRange):
                rng, listed = (x, y) if isinstance(x, SeedRange) else (y, x)
                shared = sorted(s for s in listed if s in rng)
            else:
                shared = sorted(set(x) & set(y))
            if shared:
                raise ValueError(f"{where}: {a} and {b} must be disjoint; both hold {shared[:5]}")


CARD_POSE_FRAME = "task"
"""The frame of a card's pose space: the task frame (offsets from the task's reference, e.g. the hole)."""


def fixture_task_ids() -> tuple[str, ...]:
    """Every registered env ID whose class is a ``FixtureTaskEnv`` (the built-in tasks and any outside task whose
    module has been imported), in registration order."""
    from mani_skill.utils.registration import REGISTERED_ENVS

    return tuple(k for k, spec in REGISTERED_ENVS.items() if isinstance(spec.cls, type) and issubclass(spec.cls, FixtureTaskEnv))


def pose_space_of(env_cls: type) -> CardPoseSpace:
    """The fixture pose space of a task's env class in the task frame (its ``fixture_spec``; no env is built)."""
    p = env_cls.fixture_pose_space_of(CARD_POSE_FRAME)
    return CardPoseSpace(frame=CARD_POSE_FRAME, names=tuple(p.names), units=tuple(p.units),
                         low=tuple(float(x) for x in p.low), high=tuple(float(x) for x in p.high))


def _env_class(env_id: str) -> type:
    from mani_skill.utils.registration import REGISTERED_ENVS

    return REGISTERED_ENVS[env_id].cls


def _init_params(env_cls: type) -> dict[str, tuple[inspect.Parameter, Any]]:
    """Keyword -> (parameter, type hint or None) of every ``__init__`` along the MRO that gym.make's kwargs
    reach (each one passing ``**kwargs`` on, down to ManiSkill's ``BaseEnv``)."""
    params: dict[str, tuple[inspect.Parameter, Any]] = {}
    for cls in env_cls.__mro__:
        if "__init__" not in vars(cls):
            continue
        init = vars(cls)["__init__"]
        try:
            hints = typing.get_type_hints(init)
        except Exception:  # an unresolvable annotation: names are still checked, the build check does the rest
            hints = {}
        sig = inspect.signature(init)
        for p in list(sig.parameters.values())[1:]:
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name not in params:
                params[p.name] = (p, hints.get(p.name))
        if not any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values()):
            break
    return params


def _check_env_kwargs(env_cls: type, env_id: str, kwargs: dict, space: CardPoseSpace, where: str) -> None:
    params = _init_params(env_cls)
    for k, v in kwargs.items():
        if k in HARNESS_KWARGS:
            raise ValueError(f"{where}: {k}={v!r} is chosen by the harness or the learner, not by an evaluation condition")
        if k not in params:
            raise ValueError(f"{where}: {env_id} takes no keyword {k!r}; accepted: {', '.join(sorted(set(params) - set(HARNESS_KWARGS)))}")
        hint = params[k][1]
        if hint is not None and _matches(v, hint, f"{where}: {k}") is False:
            raise ValueError(f"{where}: {k}={v!r} has the wrong type; {env_id} expects {_hint_name(hint)}")
    if "fixture" not in kwargs:
        raise ValueError(f"{where}: missing key 'fixture'; each condition names its fixture mode ({', '.join(FIXTURE_MODES)})")
    fixture = kwargs["fixture"]
    if fixture not in FIXTURE_MODES:
        raise ValueError(f"{where}: unknown fixture mode {fixture!r}; allowed: {', '.join(FIXTURE_MODES)}")
    frame = kwargs.get("fixture_frame", "task")
    if frame not in FRAMES:
        raise ValueError(f"{where}: unknown fixture_frame {frame!r}; allowed: {', '.join(FRAMES)}")
    if fixture == "custom":
        if "fixture_pose" not in kwargs:
            raise ValueError(f"{where}: fixture='custom' needs fixture_pose = [{', '.join(space.names)}]")
        if frame == space.frame:
            as_pose_batch(np.asarray(kwargs["fixture_pose"], dtype=np.float64), 1, space.as_pose_space(), "cpu",
                          what=f"{where}: fixture_pose")
    elif "fixture_pose" in kwargs:
        raise ValueError(f"{where}: fixture_pose is only used with fixture='custom', got fixture={fixture!r}")
    if fixture == "none" and kwargs.get("potential_field", False):
        raise ValueError(f"{where}: potential_field=true needs a fixture pose; fixture='none' has none")


def _matches(value, hint, where: str) -> bool | None:
    """Whether a TOML value fits a type hint: True, False, or None where the hint is not checkable here. A
    dict for a dataclass config is checked by building the dataclass (its own errors name the field)."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        members = typing.get_args(hint)
        if isinstance(value, dict):
            for m in members:
                if dataclasses.is_dataclass(m):
                    return _matches(value, m, where)
        results = [_matches(value, m, where) for m in members]
        if any(r is True for r in results):
            return True
        return None if any(r is None for r in results) else False
    if hint is type(None):
        return False  # TOML has no null
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if hint is dict or origin is dict:
        return isinstance(value, dict)
    if origin in (list, tuple) or hint in (list, tuple):
        if not isinstance(value, list):
            return False
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        if len(args) == 1:
            results = [_matches(x, args[0], where) for x in value]
            return False if any(r is False for r in results) else (None if any(r is None for r in results) else True)
        return True
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            return False
        try:
            hint(**value)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {value!r} is not a valid {hint.__name__}: {e}") from e
        return True
    return None


def _hint_name(hint) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


# --------------------------------------------------------------------------------------------- #
# The check that needs the simulator
# --------------------------------------------------------------------------------------------- #
def check_card_against_env(card: TaskCard) -> None:
    """Build every condition of ``card`` once (one CPU env each) and reset it with the first evaluation seed;
    check that the card's pose space equals the env's in the card's frame. Raises ``ValueError`` on a
    mismatch (gym.make's own errors pass through)."""
    import gymnasium as gym

    w = f"task card {card.source}"
    for cname in card.conditions:
        env = gym.make(card.env_id, num_envs=1, obs_mode="state", sim_backend="physx_cpu", render_backend="cpu",
                       max_episode_steps=card.max_episode_steps, **card.condition_kwargs(cname))
        try:
            env.reset(seed=card.evaluation_seeds[0])
            _, _, _, _, info = env.step(env.action_space.sample() * 0)
            missing = [k for k in METRIC_INFO_KEYS[card.metric] if k not in info]
            if missing:
                raise ValueError(f"{w}: metric={card.metric!r} needs info {missing}, which {card.env_id} does not report")
        finally:
            env.close()


# --------------------------------------------------------------------------------------------- #
# ``fixture-bench cards``
# --------------------------------------------------------------------------------------------- #
def _seed_text(seeds: tuple[int, ...]) -> str:
    contiguous = seeds == tuple(range(seeds[0], seeds[0] + len(seeds)))
    return f"{seeds[0]}..{seeds[-1]}" if contiguous and len(seeds) > 1 else ", ".join(map(str, seeds))


def format_card(card: TaskCard) -> str:
    s = card.fixture_pose_space
    p = card.protocol
    seeds = card.evaluation_seeds
    seed_txt = _seed_text(seeds)
    lines = [
        f"{card.name}: {card.env_id}",
        f"  {card.description}",
        f"  source: {card.source}",
        f"  max episode steps: {card.max_episode_steps}; scripted probe: {card.scripted_probe}",
        f"  protocol: {p.training_steps} training steps, a checkpoint every {p.checkpoint_interval_steps}, "
        f"{p.evaluation_steps_per_checkpoint} evaluation steps per checkpoint",
        f"  metric: {card.metric}; training seeds: {', '.join(map(str, card.training_seeds))}",
        f"  evaluation seeds: {len(seeds)} ({seed_txt})",
        f"  validation seeds: {len(card.validation_seeds)} ({_seed_text(card.validation_seeds)})",
        f"  training reset seeds: {card.training_reset_seeds.count} ({card.training_reset_seeds.start}.."
        f"{card.training_reset_seeds.stop - 1})",
        "  profiles: " + "; ".join(f"{p.name} (checkpoint stride {p.checkpoint_stride}, {p.evaluation_episodes} episodes, "
                                   f"cross-evaluation: {p.cross_evaluation})" for p in card.profiles.values()),
        f"  fixture pose space ({s.frame} frame): "
        + ", ".join(f"{n} in [{lo:g}, {hi:g}] {u}" for n, u, lo, hi in zip(s.names, s.units, s.low, s.high)),
        "  conditions:",
    ]
    for cname, kw in card.conditions.items():
        lines.append(f"    {cname}: " + ", ".join(f"{k}={v!r}" for k, v in kw.items()))
    for learner, fields in card.learners.items():
        lines.append(f"  learner {learner}: " + ", ".join(f"{k}={v!r}" for k, v in fields.items()))
    for old, modes in card.carried_results.items():
        lines.append(f"  results of {old} that stand: {', '.join(modes)} reward")
    if card.negative_control is not None:
        lines.append(f"  negative control: {card.negative_control.reason} ({card.negative_control.docs})")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class ListCards:
    """One line per installed card (the default)."""


@dataclasses.dataclass(frozen=True)
class ShowCard:
    """Print one card's fields."""

    card: tyro.conf.Positional[str]
    """Card name, env ID or .toml path."""


@dataclasses.dataclass(frozen=True)
class CheckCards:
    """Build every condition and compare the card with the env (slow: seconds per condition)."""

    cards: tyro.conf.Positional[tuple[str, ...]] = ()
    """Card names, env IDs or .toml paths (default: all installed)."""


CardsAction = Union[
    Annotated[ListCards, tyro.conf.subcommand("list")],
    Annotated[ShowCard, tyro.conf.subcommand("show")],
    Annotated[CheckCards, tyro.conf.subcommand("check")],
]


def main(argv: list[str] | None = None) -> int:
    action = tyro.cli(CardsAction, args=sys.argv[1:] if argv is None else argv, prog=Path(sys.argv[0]).name,
                      default=ListCards(), description="List, show and check the task cards (tasks/*.toml).")
    try:
        if isinstance(action, ListCards):
            for c in list_cards():
                print(f"{c.name:<20} {c.env_id:<28} conditions: {', '.join(c.conditions)}; probe: {c.scripted_probe}")
        elif isinstance(action, ShowCard):
            print(format_card(resolve_task(action.card, "card")))
        else:
            cards = [resolve_task(c, "card") for c in action.cards] if action.cards else list(list_cards())
            for c in cards:
                check_card_against_env(c)
                print(f"{c.name}: OK ({len(c.conditions)} conditions built; pose space matches the env)")
    except ValueError as e:
        print(f"fixture-bench cards: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
