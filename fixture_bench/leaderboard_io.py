"""Split by the structure move (docs/moves.md): writing and names into :mod:`fixture_bench.io`, provenance into
:mod:`fixture_bench.results.provenance`, schemas and loading into :mod:`fixture_bench.results.store`, tables into
:mod:`fixture_bench.results.tables`. The old names work for one release."""

import warnings

from fixture_bench._compat import REMOVED_IN
from fixture_bench.io import (_json_default, atomic_write_bytes, atomic_write_json, atomic_write_text,  # noqa: F401
                              check_out_dir, check_results_folder, path_inside, read_json, safe_name)
from fixture_bench.results.provenance import (DIRTY_ACCEPTED, _cpu_model, _version, commit_label,  # noqa: F401
                                              describe_machine, git_state, host_kind, refuse_dirty, result_git,
                                              utc_timestamp)
from fixture_bench.results.store import (RESULT_KINDS, check_int, check_number, check_rate, check_type,  # noqa: F401
                                         field_of, load_results, validate_result, write_result)
from fixture_bench.results.tables import (RENDERERS, RenderConfig, _commit_cell, _fmt, _machine_cell,  # noqa: F401
                                          check_leaderboards_dir, main, markdown_table, regenerate_leaderboard,
                                          regenerate_table_after_run, render_robustness, render_throughput)
from fixture_bench.results.store import SCHEMAS as _SCHEMAS

SCHEMAS = {k: _SCHEMAS[k].schema for k in ("throughput", "robustness")}
"""The old table of schema tags of the two benchmark kinds it held."""

if __name__ == "__main__":
    from fixture_bench._compat import run_moved

    run_moved("fixture_bench.results.tables")
else:
    warnings.warn(f"fixture_bench.leaderboard_io was split into fixture_bench.io and fixture_bench.results; the old "
                  f"name works until {REMOVED_IN} (docs/moves.md)", DeprecationWarning, stacklevel=2)
