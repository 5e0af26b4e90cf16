"""Continuous-armed bandits for choosing a fixture pose: SmoothedZooming (Algorithm 1 of Shao et al., 2020) and
the references Zooming, UCB1Grid and UniformRandom behind one ask/tell interface (``algorithms``), PyXAB's HOO
as an optional outside reference (``external``), fixture-like test landscapes (``landscapes``) and their
regret benchmark (``python -m fixture_bench.benchmarks.bandit_regret``).

Pure numpy: nothing here imports the simulator or torch (the benchmark's provenance record imports torch
only to describe the machine).
"""

from fixture_bench.bandits.algorithms import (ALGORITHMS, Bandit, SmoothedZooming, UCB1Grid, UniformRandom, Zooming, bandit_from_state)

__all__ = ["ALGORITHMS", "Bandit", "SmoothedZooming", "UCB1Grid", "UniformRandom", "Zooming", "bandit_from_state"]
