"""hexcube orchestration: configs, stage registry and runner, on-disk cache, reports, command line."""
