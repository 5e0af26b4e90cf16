"""The task cards (``*.toml``), data read by the harness through :mod:`fixture_bench.cards`.

This file only makes the folder the data package ``fixture_bench.task_cards`` (``setup.py`` maps it), so that
editable and regular installs both find the cards with ``importlib.resources``. No code lives here.
"""
