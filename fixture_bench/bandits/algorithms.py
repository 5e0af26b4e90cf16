"""Continuous-armed bandits over a box of fixture poses, behind one ask/tell interface.

Every algorithm is built as ``Algo(low, high, horizon, seed, **params)``:

- ``low``, ``high``: the pose box, arrays of shape ``(d,)`` with ``low < high`` in every dimension;
- ``horizon``: the number of rounds of the run (the paper's ``T^f``); ``select`` refuses to issue more;
- ``seed``: an int >= 0; the same seed and the same rewards give the same actions;
- ``reward_range``: ``(lo, hi)``, default ``(0, 1)``; rewards outside it are refused.

``select()`` (the ask) returns an action of shape ``(d,)`` inside the box; ``update(action, reward)`` (the
tell) takes an action ``select`` returned and its reward, in any order when several are pending (parallel
rounds). ``select_batch(k)`` is ``k`` selects in a row: an action already asked for but not yet told counts
as played (its ball's or arm's count goes up, its mean stays), so a batch spreads out instead of repeating
one arm. ``state_dict()`` is JSON-serialisable; ``load_state_dict`` on an algorithm built with the same
arguments continues exactly where the saved one stood (pending actions included).

Every algorithm works in the box normalised to ``[0, 1]^d`` and rewards normalised to ``[0, 1]``. Pure numpy:
this module imports nothing from the simulator or torch.
"""

from __future__ import annotations

import abc
import math
import numbers
from typing import ClassVar, Optional

import numpy as np

STATE_FORMAT = "fixture_bench.bandit_state/1"
ACTION_MATCH_TOL = 1e-6
"""An action passed to ``update`` matches a pending one if every coordinate is within this fraction of the box
width: it survives a float32 round trip (relative error ~6e-8), but not a different pose."""
MAX_ARMS = 100_000
"""Largest initial mesh or grid (balls / arms) an algorithm builds; beyond it, ask for a coarser one."""


# --------------------------------------------------------------------------------------------- #
# Argument checks
# --------------------------------------------------------------------------------------------- #
def _check_box(low, high) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo = np.asarray(low, dtype=np.float64)
        hi = np.asarray(high, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"low and high must be arrays of numbers, got {low!r} and {high!r} ({e})") from None
    if lo.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
        raise ValueError(f"low and high must be 1-D arrays of the same shape (d,) with d >= 1; got shapes {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"low and high must be finite; got low={lo.tolist()}, high={hi.tolist()}")
    bad = np.flatnonzero(~(lo < hi))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"low must be < high in every dimension; dimension {i}: low {lo[i]!r} >= high {hi[i]!r}")
    return lo, hi


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def _check_positive(name: str, value, maximum: Optional[float] = None) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be in (0, {maximum:g}], got {value!r}")
    return float(value)


def _check_reward_range(reward_range) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in reward_range)
    except (TypeError, ValueError):
        raise ValueError(f"reward_range must be a pair (lo, hi) of numbers, got {reward_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"reward_range must be finite with lo < hi, got {reward_range!r}")
    return lo, hi


def halton(n: int, d: int) -> np.ndarray:
    """The first ``n`` points (index 1 on: index 0 is the origin) of the Halton sequence in ``[0, 1)^d``: a
    deterministic, evenly spread point set in any dimension."""
    primes: list[int] = []
    k = 2
    while len(primes) < d:
        if all(k % p for p in primes):
            primes.append(k)
        k += 1
    out = np.empty((n, d))
    for j, b in enumerate(primes):
        i = np.arange(1, n + 1)
        x = np.zeros(n)
        f = 1.0
        while np.any(i > 0):
            f /= b
            x += f * (i % b)
            i //= b
        out[:, j] = x
    return out


def uniform_in_ball_and_box(rng: np.random.Generator, centre: np.ndarray, radius: float, tries: int = 64) -> np.ndarray:
    """One point uniform in the Euclidean ball ``(centre, radius)`` intersected with ``[0, 1]^d`` (rejection
    from the ball; a centre inside the box keeps at least 2^-d of the ball, so a few batches suffice)."""
    d = centre.size
    for _ in range(200):
        g = rng.standard_normal((tries, d))
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)
        x = centre + g * (radius * rng.random(tries) ** (1.0 / d))[:, None]
        ok = np.all((x >= 0.0) & (x <= 1.0), axis=1)
        if ok.any():
            return x[int(np.argmax(ok))]
    raise RuntimeError(f"no point of the ball (centre {centre.tolist()}, radius {radius}) inside the box after "
                       f"{200 * tries} draws: a {d}-D ball keeps too little of itself inside [0, 1]^d")


# --------------------------------------------------------------------------------------------- #
# The interface
# --------------------------------------------------------------------------------------------- #
class Bandit(abc.ABC):
    """The ask/tell interface (see the module docstring). Subclasses implement ``_select_u`` (a normalised
    action given the pending ones), ``_update_u`` (a told normalised action and reward), ``_params`` and
    ``_get_state`` / ``_set_state``."""

    name: ClassVar[str] = ""
    max_pending: ClassVar[Optional[int]] = None
    """How many actions may be asked for before their rewards are told (None: any number)."""

    def __init__(self, low, high, horizon, seed, *, reward_range=(0.0, 1.0)):
        self.low, self.high = _check_box(low, high)
        self.dim = int(self.low.size)
        self.horizon = _check_int("horizon", horizon, 1)
        self.seed = _check_int("seed", seed, 0)
        self.reward_range = _check_reward_range(reward_range)
        self._width = self.high - self.low
        self._rng = np.random.default_rng(self.seed)
        self._pending_a: list[np.ndarray] = []  # as returned by select (box units)
        self._pending_u: list[np.ndarray] = []  # the same, normalised, exactly as the algorithm chose them
        self.n_told = 0

    # -- public ------------------------------------------------------------------------------- #
    @property
    def n_pending(self) -> int:
        return len(self._pending_a)

    @property
    def n_selected(self) -> int:
        """Actions issued so far (told and pending)."""
        return self.n_told + self.n_pending

    def select(self) -> np.ndarray:
        """The next action to play, shape ``(d,)``, inside ``[low, high]``."""
        if self.n_selected >= self.horizon:
            raise RuntimeError(f"{type(self).__name__}: the horizon of {self.horizon} rounds is used up "
                               f"({self.n_told} told, {self.n_pending} pending)")
        if self.max_pending is not None and self.n_pending >= self.max_pending:
            raise RuntimeError(f"{type(self).__name__} allows {self.max_pending} pending action(s); tell the reward of "
                               "the pending one first")
        u = np.clip(np.asarray(self._select_u(), dtype=np.float64), 0.0, 1.0)
        a = np.clip(self.low + u * self._width, self.low, self.high)
        self._pending_u.append(u)
        self._pending_a.append(a)
        return a.copy()

    def select_batch(self, k: int) -> np.ndarray:
        """``k`` actions at once, shape ``(k, d)``: the same as ``k`` calls of ``select``."""
        k = _check_int("k", k, 1)
        room = self.horizon - self.n_selected
        if k > room:
            raise ValueError(f"k={k} actions exceed what is left of the horizon ({room} of {self.horizon})")
        if self.max_pending is not None and self.n_pending + k > self.max_pending:
            raise ValueError(f"k={k}: {type(self).__name__} allows at most {self.max_pending} pending action(s), "
                             f"{self.n_pending} are pending")
        return np.stack([self.select() for _ in range(k)])

    def update(self, action, reward) -> None:
        """Tell the reward of an action that ``select`` returned."""
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"action must be an array of {self.dim} numbers, got {action!r}") from None
        if a.shape != (self.dim,):
            raise ValueError(f"action must have shape ({self.dim},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        tol = ACTION_MATCH_TOL * self._width
        outside = np.flatnonzero((a < self.low - tol) | (a > self.high + tol))
        if outside.size:
            i = int(outside[0])
            raise ValueError(f"action {a.tolist()} is outside the box: dimension {i} = {a[i]!r} not in "
                             f"[{self.low[i]!r}, {self.high[i]!r}]")
        if isinstance(reward, (bool, np.bool_)) or not isinstance(reward, numbers.Real):
            raise ValueError(f"reward must be a real number, got {reward!r} ({type(reward).__name__})")
        r = float(reward)
        lo, hi = self.reward_range
        if not math.isfinite(r):
            raise ValueError(f"reward must be finite, got {r!r}")
        if not lo <= r <= hi:
            raise ValueError(f"reward {r!r} is outside reward_range [{lo!r}, {hi!r}]")
        for i, p in enumerate(self._pending_a):
            if np.all(np.abs(p - a) <= tol):
                break
        else:
            raise ValueError(f"action {a.tolist()} was not returned by select() or its reward was already told "
                             f"({self.n_pending} action(s) pending)")
        self._pending_a.pop(i)
        u = self._pending_u.pop(i)
        self._update_u(u, (r - lo) / (hi - lo))
        self.n_told += 1

    def config(self) -> dict:
        """The constructor's arguments, JSON-serialisable."""
        return {"low": self.low.tolist(), "high": self.high.tolist(), "horizon": self.horizon, "seed": self.seed,
                "reward_range": list(self.reward_range), "params": self._params()}

    def state_dict(self) -> dict:
        """Everything needed to continue, JSON-serialisable (lists, floats, ints, strings)."""
        return {"format": STATE_FORMAT, "algo": self.name, "config": self.config(),
                "rng": self._rng.bit_generator.state, "n_told": self.n_told,
                "pending_a": [p.tolist() for p in self._pending_a], "pending_u": [p.tolist() for p in self._pending_u],
                "algo_state": self._get_state()}

    def load_state_dict(self, state: dict) -> None:
        """Continue from ``state`` (from ``state_dict`` of an algorithm built with the same arguments)."""
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise ValueError(f"not a bandit state (format {state.get('format') if isinstance(state, dict) else None!r}, "
                             f"expected {STATE_FORMAT!r})")
        if state.get("algo") != self.name:
            raise ValueError(f"state of algorithm {state.get('algo')!r} cannot be loaded into {self.name!r}")
        mine = self.config()
        theirs = state.get("config", {})
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        if diff:
            raise ValueError(f"state was saved with different arguments ({', '.join(diff)}): "
                             + "; ".join(f"{k}: saved {theirs.get(k)!r}, here {mine.get(k)!r}" for k in diff))
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng"]
        pa = [np.asarray(p, dtype=np.float64) for p in state["pending_a"]]
        pu = [np.asarray(p, dtype=np.float64) for p in state["pending_u"]]
        if len(pa) != len(pu) or any(p.shape != (self.dim,) for p in pa + pu):
            raise ValueError("state's pending actions are malformed")
        self._set_state(state["algo_state"], int(state["n_told"]))
        self._rng = rng
        self._pending_a, self._pending_u = pa, pu
        self.n_told = int(state["n_told"])

    # -- for subclasses ----------------------------------------------------------------------- #
    @abc.abstractmethod
    def _select_u(self) -> np.ndarray:
        """A normalised action in [0, 1]^d, given the pending ones."""

    @abc.abstractmethod
    def _update_u(self, u: np.ndarray, y: float) -> None:
        """Take a told normalised action and its normalised reward."""

    def _params(self) -> dict:
        return {}

    def _get_state(self) -> dict:
        return {}

    def _set_state(self, s: dict, n_told: int) -> None:
        pass

    def _argmax_random_tie(self, values: np.ndarray) -> int:
        top = np.flatnonzero(values >= values.max() - 1e-12)
        return int(top[0]) if top.size == 1 else int(self._rng.choice(top))


# --------------------------------------------------------------------------------------------- #
# Zooming with and without smoothing
# --------------------------------------------------------------------------------------------- #
class _ZoomingBase(Bandit):
    """Covering balls of adaptive radius (Kleinberg, Slivkins and Upfal's zooming) with the statistics of
    Algorithm 1 of Shao et al. (2020); see ``SmoothedZooming`` for the rules and their interpretation. The
    subclasses differ only in the action played inside the selected ball."""

    def __init__(self, low, high, horizon, seed, *, h: float = 0.2, radius_scale: Optional[float] = None,
                 coverage_points: int = 4096, recount: bool = False, reward_range=(0.0, 1.0)):
        super().__init__(low, high, horizon, seed, reward_range=reward_range)
        self.h = _check_positive("h", h, maximum=1.0)
        if not isinstance(recount, (bool, np.bool_)):
            raise ValueError(f"recount must be True or False, got {recount!r}")
        self.recount = bool(recount)
        self.radius_scale = self.h if radius_scale is None else _check_positive("radius_scale", radius_scale)
        self.coverage_points = _check_int("coverage_points", coverage_points, 1)
        self._radius_scale_arg = radius_scale
        axis = np.unique(np.minimum(np.arange(math.ceil(1.0 / self.h - 1e-9) + 1) * self.h, 1.0))
        n_mesh = axis.size ** self.dim
        if n_mesh > MAX_ARMS:
            raise ValueError(f"h={self.h} in {self.dim}-D makes a mesh of {n_mesh} balls (more than {MAX_ARMS}); use a larger h")
        mesh = np.stack(np.meshgrid(*([axis] * self.dim), indexing="ij"), axis=-1).reshape(-1, self.dim)
        self._check = halton(self.coverage_points, self.dim)
        self._centres = mesh
        self._radii = np.full(len(mesh), self.h)
        self._n = np.zeros(len(mesh), dtype=np.int64)
        self._sum = np.zeros(len(mesh))
        self._hist_u = np.empty((self.horizon, self.dim))
        self._hist_y = np.empty(self.horizon)
        self._cover = self._cover_counts()
        self._activate_uncovered(0)  # from 5-D on, radius-h balls on a spacing-h mesh leave gaps

    # -- radii and coverage ------------------------------------------------------------------- #
    def _r(self, n):
        """Confidence radius after ``n`` counted actions."""
        return self.radius_scale / np.sqrt(np.asarray(n, dtype=np.float64) + 1.0)

    def _cover_counts(self) -> np.ndarray:
        cover = np.zeros(len(self._check), dtype=np.int64)
        for s in range(0, len(self._centres), 512):
            c, r = self._centres[s:s + 512], self._radii[s:s + 512]
            d = np.linalg.norm(self._check[:, None, :] - c[None], axis=-1)
            cover += np.sum(d <= r[None] + 1e-12, axis=1)
        return cover

    def _count_in(self, centre: np.ndarray, radius: float, t: int) -> tuple[int, float]:
        """Count and reward sum of the first ``t`` told actions inside the ball."""
        if t == 0:
            return 0, 0.0
        inside = np.linalg.norm(self._hist_u[:t] - centre, axis=1) <= radius + 1e-12
        return int(inside.sum()), float(self._hist_y[:t][inside].sum())

    def _activate_uncovered(self, t: int) -> None:
        """Activate a ball at every check point no ball covers, lowest Halton index first. A new ball is born at
        radius h: it counts the first ``t`` told actions within h and shrinks at once to the radius that count
        gives (with ``recount``, its statistics are then recounted inside the shrunk ball)."""
        while True:
            unc = np.flatnonzero(self._cover == 0)
            if unc.size == 0:
                return
            c = self._check[unc[0]].copy()
            n, s = self._count_in(c, self.h, t)
            rho = min(self.h, float(self._r(n)))
            if self.recount:
                n, s = self._count_in(c, rho, t)
            self._centres = np.vstack([self._centres, c[None]])
            self._radii = np.append(self._radii, rho)
            self._n = np.append(self._n, n)
            self._sum = np.append(self._sum, s)
            self._cover += np.linalg.norm(self._check - c, axis=1) <= rho + 1e-12

    # -- the interface ------------------------------------------------------------------------ #
    def _index(self) -> np.ndarray:
        n_eff = self._n.copy()
        for p in self._pending_u:  # asked-for actions count as played: a batch spreads out
            n_eff += np.linalg.norm(self._centres - p, axis=1) <= self._radii + 1e-12
        mean = np.where(self._n > 0, self._sum / np.maximum(self._n, 1), 1.0)  # unvisited: the range's top
        return mean + 2.0 * self._r(n_eff)

    def _select_u(self) -> np.ndarray:
        return self._play(self._argmax_random_tie(self._index()))

    @abc.abstractmethod
    def _play(self, ball: int) -> np.ndarray:
        """The normalised action played for the selected ball (its centre, or a draw inside it)."""

    def _update_u(self, u: np.ndarray, y: float) -> None:
        t = self.n_told
        self._hist_u[t], self._hist_y[t] = u, y
        t1 = t + 1
        inside = np.flatnonzero(np.linalg.norm(self._centres - u, axis=1) <= self._radii + 1e-12)
        self._n[inside] += 1
        self._sum[inside] += y
        rho_new = np.minimum(self._radii[inside], self._r(self._n[inside]))
        shrink = rho_new < self._radii[inside]
        for b, rho in zip(inside[shrink], rho_new[shrink]):
            d_check = np.linalg.norm(self._check - self._centres[b], axis=1)
            self._cover -= (d_check <= self._radii[b] + 1e-12) & ~(d_check <= rho + 1e-12)
            self._radii[b] = rho
            if self.recount:
                d_hist = np.linalg.norm(self._hist_u[:t1] - self._centres[b], axis=1) <= rho + 1e-12
                self._n[b] = int(d_hist.sum())
                self._sum[b] = float(self._hist_y[:t1][d_hist].sum())
        self._activate_uncovered(t1)

    # -- introspection and state -------------------------------------------------------------- #
    @property
    def n_balls(self) -> int:
        return len(self._centres)

    def balls(self) -> dict[str, np.ndarray]:
        """The active balls: centres and radii in the normalised box, counts and mean normalised rewards."""
        mean = np.where(self._n > 0, self._sum / np.maximum(self._n, 1), np.nan)
        return {"centre_u": self._centres.copy(), "radius_u": self._radii.copy(), "n": self._n.copy(), "mean": mean}

    def _params(self) -> dict:
        return {"h": self.h, "radius_scale": self._radius_scale_arg, "coverage_points": self.coverage_points,
                "recount": self.recount}

    def _get_state(self) -> dict:
        t = self.n_told
        return {"centres": self._centres.tolist(), "radii": self._radii.tolist(), "n": self._n.tolist(),
                "sum": self._sum.tolist(), "hist_u": self._hist_u[:t].tolist(), "hist_y": self._hist_y[:t].tolist()}

    def _set_state(self, s: dict, n_told: int) -> None:
        centres = np.asarray(s["centres"], dtype=np.float64).reshape(-1, self.dim)
        radii = np.asarray(s["radii"], dtype=np.float64)
        n = np.asarray(s["n"], dtype=np.int64)
        sums = np.asarray(s["sum"], dtype=np.float64)
        hist_u = np.asarray(s["hist_u"], dtype=np.float64).reshape(-1, self.dim)
        hist_y = np.asarray(s["hist_y"], dtype=np.float64)
        if not (len(centres) == len(radii) == len(n) == len(sums)) or not (len(hist_u) == len(hist_y) == n_told):
            raise ValueError("state's balls or history are malformed (lengths disagree)")
        self._centres, self._radii, self._n, self._sum = centres, radii, n, sums
        self._hist_u[:n_told], self._hist_y[:n_told] = hist_u, hist_y
        self._cover = self._cover_counts()


class SmoothedZooming(_ZoomingBase):
    """Smoothed Zooming, Algorithm 1 of Shao, Migimatsu and Bohg (2020), in the box normalised to ``[0, 1]^d``.

    - Start: Euclidean covering balls of radius ``h`` (default 0.2) centred on the mesh ``{0, h, 2h, ..., 1}^d``
      (the paper's ``Set{ceil(x/h)}``).
    - Select the ball with the largest ``mu + 2 r(n)``; a ball that counts no action yet has ``mu`` = the
      reward range's top (1 after normalisation). Ties go to a uniformly random one of them.
    - Play an action drawn uniformly inside the selected ball (intersected with the box): the smoothing.
    - Count every told action in every ball that contains it: ``n`` and ``mu`` of a ball are over the actions
      that fell inside it, whichever ball they were played from.
    - Confidence radius ``r(n) = radius_scale * sqrt(1 / (n + 1))`` with ``radius_scale = h`` by default: the
      paper's ``sqrt(2 log T / (n + 1))`` rescaled so that a ball with no count has radius ``h``. The paper's
      constant in the normalised box is ``sqrt(2 log 400) = 3.5`` at ``T = 400``, a radius twice the box's
      diagonal: every ball would average the whole box for hundreds of rounds (uniform random play), and the
      ``2 r`` bonus would swamp rewards in [0, 1]. ``radius_scale=sqrt(2 log T)`` gives the paper's constant
      (radii capped at ``h``), which the benchmark runs as a variant.
    - Activation: whenever a point is no longer covered by any ball, activate a ball centred there.

    Where Algorithm 1 had to be interpreted:

    1. A ball's radius is ``min(h, r(n))`` and only shrinks; its count ``n`` only grows: an action is counted
       in the balls that contain it when it is told, and stays counted when a ball later shrinks past it (as
       the zooming algorithm counts an arm's plays). Algorithm 1 instead recounts every round inside the shrunk
       ball (its lines 7-9: ``n_t``, ``mu_t`` over ``B_t``). ``recount=True`` does that (with radii that still
       only shrink: repeated literally, a ball whose recount drops grows back the next round, and in 3-D, count
       ~ radius^3, that fixed point is unstable). It is not the default because the recount makes balls forget
       the actions between their old and new radius, the played ball often its own action, so balls with no
       count (``mu`` at the range's top) keep reappearing and draw the play: on the benchmark's peg_wall
       landscape (seeds 0-2) 288-306 of 400 rounds went to such balls (84-90 without the recount), and the
       regret was barely below uniform random play (``leaderboards/bandits.md``, row
       ``smoothed_zooming_recount``). This choice was made after seeing that result.
    2. "Some arm is not covered" is checked on a fixed Halton point set of ``coverage_points`` points (default
       4096; about 0.06 apart in 3-D): a gap finer than that set goes unnoticed. A new ball is centred at the
       uncovered check point with the lowest index ("pick any such arm"), born at radius ``h``: it counts the
       actions already within ``h`` of its centre and shrinks at once to the radius that count gives.
    3. The metric ``D`` is Euclidean in the normalised box (each pose dimension scaled by its range).
    4. Asked-for actions whose rewards are pending count in ``n`` (not in ``mu``) for the selection index
       only, so a batch of parallel rounds spreads over balls; geometry changes only when rewards are told.
    """

    name = "smoothed_zooming"

    def _play(self, ball: int) -> np.ndarray:
        return uniform_in_ball_and_box(self._rng, self._centres[ball], float(self._radii[ball]))


class Zooming(_ZoomingBase):
    """Zooming without smoothing: the same balls, statistics, radii and activation as ``SmoothedZooming``, but
    the action played is the selected ball's centre (Kleinberg, Slivkins and Upfal's algorithm, with
    Algorithm 1's counting of every action in every ball that contains it)."""

    name = "zooming"

    def _play(self, ball: int) -> np.ndarray:
        return self._centres[ball].copy()


# --------------------------------------------------------------------------------------------- #
# References
# --------------------------------------------------------------------------------------------- #
class UCB1Grid(Bandit):
    """UCB1 (Auer et al., 2002) on a fixed grid: ``points_per_dim`` cell centres per dimension.

    ``points_per_dim=None`` takes the uniform discretisation that suits a Lipschitz reward over the horizon:
    ``K ~ (T / log T)^(d / (d + 2))`` arms in all, i.e. ``max(2, round((T / log T)^(1 / (d + 2))))`` per
    dimension (2 for T = 400 in 3-D). Index: mean + sqrt(2 log t / n); arms never played first.
    """

    name = "ucb1_grid"

    def __init__(self, low, high, horizon, seed, *, points_per_dim: Optional[int] = None, reward_range=(0.0, 1.0)):
        super().__init__(low, high, horizon, seed, reward_range=reward_range)
        self._points_arg = points_per_dim
        if points_per_dim is None:
            t = max(self.horizon, 3)
            points_per_dim = max(2, round((t / math.log(t)) ** (1.0 / (self.dim + 2))))
        self.points_per_dim = _check_int("points_per_dim", points_per_dim, 1)
        if self.points_per_dim ** self.dim > MAX_ARMS:
            raise ValueError(f"points_per_dim={self.points_per_dim} in {self.dim}-D makes {self.points_per_dim ** self.dim} "
                             f"arms (more than {MAX_ARMS})")
        axis = (np.arange(self.points_per_dim) + 0.5) / self.points_per_dim
        self._arms = np.stack(np.meshgrid(*([axis] * self.dim), indexing="ij"), axis=-1).reshape(-1, self.dim)
        self._n = np.zeros(len(self._arms), dtype=np.int64)
        self._sum = np.zeros(len(self._arms))

    @property
    def arms_u(self) -> np.ndarray:
        return self._arms.copy()

    def _arm_of(self, u: np.ndarray) -> int:
        idx = np.clip(np.floor(u * self.points_per_dim).astype(np.int64), 0, self.points_per_dim - 1)
        return int(np.ravel_multi_index(tuple(idx), (self.points_per_dim,) * self.dim))

    def _select_u(self) -> np.ndarray:
        n_eff = self._n.copy()
        for p in self._pending_u:
            n_eff[self._arm_of(p)] += 1
        unplayed = n_eff == 0
        if unplayed.any():
            return self._arms[self._argmax_random_tie(unplayed.astype(np.float64))].copy()
        t = int(n_eff.sum())
        mean = np.where(self._n > 0, self._sum / np.maximum(self._n, 1), 1.0)
        return self._arms[self._argmax_random_tie(mean + np.sqrt(2.0 * math.log(t) / n_eff))].copy()

    def _update_u(self, u: np.ndarray, y: float) -> None:
        k = self._arm_of(u)
        self._n[k] += 1
        self._sum[k] += y

    def _params(self) -> dict:
        return {"points_per_dim": self._points_arg}

    def _get_state(self) -> dict:
        return {"n": self._n.tolist(), "sum": self._sum.tolist()}

    def _set_state(self, s: dict, n_told: int) -> None:
        n = np.asarray(s["n"], dtype=np.int64)
        sums = np.asarray(s["sum"], dtype=np.float64)
        if n.shape != self._n.shape or sums.shape != self._sum.shape:
            raise ValueError(f"state has {n.size} arms, this grid has {self._n.size}")
        self._n, self._sum = n, sums


class UniformRandom(Bandit):
    """Uniformly random actions in the box; rewards are checked and ignored."""

    name = "uniform"

    def _select_u(self) -> np.ndarray:
        return self._rng.random(self.dim)

    def _update_u(self, u: np.ndarray, y: float) -> None:
        pass


ALGORITHMS: dict[str, type[Bandit]] = {c.name: c for c in (SmoothedZooming, Zooming, UCB1Grid, UniformRandom)}
"""The package's own algorithms by name (PyXAB's HOO, an optional outside reference, is in ``external``)."""


def bandit_from_state(state: dict) -> Bandit:
    """Rebuild a saved algorithm (one of ``ALGORITHMS`` or ``hoo``) from ``state_dict()`` alone."""
    if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
        raise ValueError(f"not a bandit state (expected format {STATE_FORMAT!r})")
    name = state.get("algo")
    if name == "hoo":
        from fixture_bench.bandits.external import PyXABHOO

        cls: type[Bandit] = PyXABHOO
    elif name in ALGORITHMS:
        cls = ALGORITHMS[name]
    else:
        raise ValueError(f"unknown bandit {name!r}; allowed: {', '.join([*ALGORITHMS, 'hoo'])}")
    c = state["config"]
    algo = cls(c["low"], c["high"], c["horizon"], c["seed"], reward_range=tuple(c["reward_range"]), **c["params"])
    algo.load_state_dict(state)
    return algo
