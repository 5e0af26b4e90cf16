"""Only the package list lives here; everything else is in pyproject.toml.

The task cards live in the top-level ``tasks/`` (data for the harness, kept beside ``baselines/`` and
``leaderboards/``), but installed copies must find them too. pyproject's ``packages.find`` cannot map a folder
outside the package, so this maps ``tasks/`` to the data package ``fixture_bench.task_cards``: a regular wheel
copies the cards into it, and an editable install's import hook points it at ``tasks/`` itself, so a new card
needs no reinstall. ``fixture_bench.cards`` reads them with ``importlib.resources``.
"""

from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["fixture_bench", "fixture_bench.*"]) + ["fixture_bench.task_cards"],
    package_dir={"fixture_bench.task_cards": "tasks"},
    package_data={"fixture_bench.task_cards": ["*.toml"]},
)
