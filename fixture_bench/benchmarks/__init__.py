"""Benchmarks (not tests): throughput, robustness, the funnel evidence, bandit regret and the demo. Each writes
result files under a leaderboards folder and regenerates its table from all of them."""
