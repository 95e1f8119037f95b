"""Strict mode: expensive postcondition checks, switched on by HEXCUBE_STRICT=1 (tests do)."""
import os

ON: bool = os.environ.get("HEXCUBE_STRICT", "0") not in ("", "0", "false", "False")
