"""PyXAB's HOO (Bubeck et al., 2011; truncated T-HOO) behind the package's ask/tell interface: an outside
reference for the benchmark. PyXAB is optional (``pip install pyxab==0.3.0``); building ``PyXABHOO`` without it
raises ``ImportError`` saying so, and ``hoo_unavailable_reason()`` tells a caller beforehand.
"""

from __future__ import annotations

import contextlib
from typing import Optional

import numpy as np

from fixture_bench.bandits.algorithms import Bandit, _check_positive


def hoo_unavailable_reason() -> Optional[str]:
    """None if PyXAB's HOO can be imported, else why not."""
    try:
        from PyXAB.algos.HOO import T_HOO  # noqa: F401
    except ImportError as e:
        return f"PyXAB is not importable ({type(e).__name__}: {e}); pip install pyxab==0.3.0"
    return None


class PyXABHOO(Bandit):
    """T-HOO from PyXAB 0.3.0 on the normalised box ``[0, 1]^d`` (it plays the centre of the selected cell).

    PyXAB draws the dimension each cell splits along from numpy's *global* random generator; this adapter swaps
    its own seeded ``RandomState`` in around every call into PyXAB and restores the caller's global state, so
    runs are reproducible and nothing else is disturbed. HOO is sequential: one action may be pending at a time.
    The state round trip replays the told history into a fresh tree (the tree itself is not serialisable).
    """

    name = "hoo"
    max_pending = 1

    def __init__(self, low, high, horizon, seed, *, nu: float = 1.0, rho: float = 0.5, reward_range=(0.0, 1.0)):
        super().__init__(low, high, horizon, seed, reward_range=reward_range)
        reason = hoo_unavailable_reason()
        if reason is not None:
            raise ImportError(f"PyXABHOO: {reason}")
        self.nu = _check_positive("nu", nu)
        self.rho = _check_positive("rho", rho)
        if self.rho >= 1.0:
            raise ValueError(f"rho must be in (0, 1), got {rho!r}")
        self._history: list[tuple[list[float], float]] = []
        self._build()

    def _build(self) -> None:
        from PyXAB.algos.HOO import T_HOO

        self._np_state = np.random.RandomState(self.seed).get_state()
        with self._global_rng():
            self._algo = T_HOO(nu=self.nu, rho=self.rho, rounds=self.horizon, domain=[[0.0, 1.0]] * self.dim)

    @contextlib.contextmanager
    def _global_rng(self):
        outer = np.random.get_state()
        np.random.set_state(self._np_state)
        try:
            yield
        finally:
            self._np_state = np.random.get_state()
            np.random.set_state(outer)

    def _pull(self) -> np.ndarray:
        with self._global_rng():
            return np.asarray(self._algo.pull(self.n_told + 1), dtype=np.float64)

    def _select_u(self) -> np.ndarray:
        return self._pull()

    def _update_u(self, u: np.ndarray, y: float) -> None:
        with self._global_rng():
            self._algo.receive_reward(self.n_told + 1, y)
        self._history.append((u.tolist(), y))

    def _params(self) -> dict:
        return {"nu": self.nu, "rho": self.rho}

    def _get_state(self) -> dict:
        return {"history": [[u, y] for u, y in self._history]}

    def _set_state(self, s: dict, n_told: int) -> None:
        history = [(list(map(float, u)), float(y)) for u, y in s["history"]]
        if len(history) != n_told:
            raise ValueError(f"state's history has {len(history)} rounds, n_told is {n_told}")
        self._build()
        self._history = []
        for t, (u, y) in enumerate(history):
            self.n_told = t
            got = self._pull()
            if not np.array_equal(got, np.asarray(u)):
                raise ValueError(f"replaying the HOO history diverged at round {t}: PyXAB pulled {got.tolist()}, "
                                 f"the state has {u}")
            self._update_u(got, y)
        self.n_told = n_told

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        # A pending action is the next pull: pull it again so PyXAB's internal path points at it.
        if self._pending_u:
            got = self._pull()
            if not np.array_equal(got, self._pending_u[0]):
                raise ValueError(f"replaying HOO's pending pull gave {got.tolist()}, the state has {self._pending_u[0].tolist()}")
