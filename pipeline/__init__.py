"""hexcube orchestration: configs, stage registry and runner, on-disk cache, reports, command line."""
import stages  # noqa: F401  (first: it sets the BLAS thread default before anything loads numpy)
