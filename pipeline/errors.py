"""Pipeline-level errors and warnings (stage errors live in stages.mesh.errors)."""
from stages.mesh.errors import HexcubeError


class ConfigError(HexcubeError, ValueError):
    """A configuration file, table, key or value is invalid."""


class CacheWarning(UserWarning):
    """A cached stage could not be used and is being recomputed."""


class LowQualityError(HexcubeError):
    """The polycube route's hex mesh breaks ``pipeline.min_polycube_sj`` or ``pipeline.max_polycube_hausdorff``: the grid mesher takes over."""
