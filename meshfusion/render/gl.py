"""Headless OpenGL through EGL (llvmpipe on a CPU), shared by the toy-world and preview renderers."""

from __future__ import annotations

from meshfusion.errors import UserError

_CONTEXT = None


def create_egl_context():
    """The process's standalone OpenGL 3.3 context (created once), with a clear error when EGL is missing."""
    global _CONTEXT
    if _CONTEXT is not None:
        return _CONTEXT
    try:
        import torch._dynamo  # noqa: F401  (triton's LLVM loaded after EGL's llvmpipe segfaults: load it first)
    except Exception:
        pass
    import moderngl

    try:
        _CONTEXT = moderngl.create_standalone_context(backend="egl")
    except Exception as e:
        raise UserError(
            f"cannot create a headless OpenGL (EGL) context ({e}); install the system libraries: apt-get install libegl1 libgl1"
        ) from e
    return _CONTEXT
