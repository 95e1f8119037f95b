"""Test-suite set-up: strict postcondition checks on, offscreen rendering, shared-data locator."""
import os
from pathlib import Path

os.environ.setdefault("HEXCUBE_STRICT", "1")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

import pytest  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HEXCUBE_SHARED", ROOT.parent / "shared"))
SURFACES = SHARED / "data" / "surfaces"


@pytest.fixture
def surfaces_dir():
    """Folder of the shared benchmark surfaces; skips the test when ../shared is absent."""
    if not SURFACES.is_dir():
        pytest.skip("../shared/data/surfaces is absent")
    return SURFACES
