"""One way into manifold3d for every caller: arrays in, (Manifold or None, status name) out.

manifold3d up to 3.x returns a Manifold whose status() names what is wrong with a non-manifold
input; 4.0 raises ManifoldError instead, and str() of its status reads "No error", not
"Error.NoError". Callers here only need the status, so both become the same answer: None and the
status name ("NotManifold" where 4.0 raised). pyproject.toml holds manifold3d below 4 all the same:
4.0 also simplifies differently, and the golden meshes are recorded with 3.x.
"""

from __future__ import annotations

import numpy as np


def to_manifold(v: np.ndarray, f: np.ndarray) -> tuple[object | None, str]:
    """(manifold3d.Manifold, "NoError") for a valid mesh; (None, status name) otherwise. v [V, 3], f [F, 3]."""
    import manifold3d as m3

    mesh = m3.Mesh64(vert_properties=np.array(v, dtype=np.float64, order="C"), tri_verts=np.array(f, dtype=np.uint64, order="C"))
    try:
        man = m3.Manifold(mesh)
    except getattr(m3, "ManifoldError", RuntimeError):  # manifold3d >= 4
        return None, "NotManifold"
    status = status_name(man)
    return (man, status) if status == "NoError" else (None, status)


def status_name(man) -> str:
    """The name of a Manifold's status, e.g. "NoError" (str() of it reads "No error" in manifold3d 4)."""
    st = man.status()
    return getattr(st, "name", None) or repr(st).split(".")[-1].rstrip(">").split(":")[0]
