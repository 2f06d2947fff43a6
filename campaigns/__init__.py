"""campaigns: specs, sampling, runners, Parquet store, analysis, figures and the ``sfrj`` CLI."""

import sfrj  # noqa: F401  (float64 JAX)
