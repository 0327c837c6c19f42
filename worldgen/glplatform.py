"""Choose the off-screen OpenGL platform (EGL or OSMesa) before PyOpenGL is imported.

PyOpenGL binds its platform at first import, so the choice cannot be undone inside a process. EGL is
probed in a short-lived subprocess that renders one tiny frame; if it works EGL is used (it uses a GPU
where there is one, and Mesa's surfaceless llvmpipe elsewhere), otherwise OSMesa. ``PYOPENGL_PLATFORM``
set by the user always wins. The choice is exported to the environment so that worker processes inherit
it without probing again.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys

log = logging.getLogger(__name__)

SUPPORTED = ("egl", "osmesa")

_PROBE = """
import numpy as np, pyrender, trimesh
r = pyrender.OffscreenRenderer(8, 8)
s = pyrender.Scene(bg_color=[0.0, 0.0, 1.0, 1.0])
s.add(pyrender.PerspectiveCamera(yfov=1.0))
c, _ = r.render(s, flags=pyrender.RenderFlags.FLAT)
r.delete()
assert c.shape == (8, 8, 3) and int(c[4, 4, 2]) == 255, c[4, 4]
"""


def probe(platform: str, timeout: float = 60.0) -> bool:
    """Return True if pyrender renders a frame with ``platform`` in a fresh subprocess."""
    env = dict(os.environ, PYOPENGL_PLATFORM=platform)
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return res.returncode == 0


def select_platform() -> str:
    """Pick and export the GL platform; idempotent within a process. Returns "egl" or "osmesa"."""
    chosen = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if chosen:
        if chosen not in SUPPORTED:
            raise RuntimeError(
                f"PYOPENGL_PLATFORM={chosen!r} is not an off-screen platform; use one of {SUPPORTED}"
            )
        if os.environ.get("MCLOC_GL_LOGGED") != chosen:
            log.info("GL platform %s (from PYOPENGL_PLATFORM)", chosen)
            os.environ["MCLOC_GL_LOGGED"] = chosen
        return chosen
    if "OpenGL" in sys.modules:
        raise RuntimeError("PyOpenGL was imported before the GL platform was chosen; import worldgen first")
    for cand in SUPPORTED:
        if probe(cand):
            os.environ["PYOPENGL_PLATFORM"] = cand
            os.environ["MCLOC_GL_LOGGED"] = cand
            log.info("GL platform %s (probed)", cand)
            return cand
        log.info("GL platform %s failed its probe", cand)
    raise RuntimeError(
        "no off-screen OpenGL platform works: install Mesa's EGL (libegl1, libegl-mesa0, libgl1-mesa-dri) "
        "or OSMesa (libosmesa6), e.g. with scripts/install.sh"
    )
