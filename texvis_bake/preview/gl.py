"""The one OpenGL context factory: moderngl standalone on EGL (Mesa llvmpipe without a GPU).

Without ``backend='egl'`` moderngl looks for an X display, which batch machines do not have.
"""
from __future__ import annotations

from ..errors import TexvisError


def create_context():
    """A standalone moderngl context (GL >= 3.3); raises TexvisError when none can be made."""
    try:
        import moderngl
    except ImportError as exc:      # pragma: no cover - a dependency of the package
        raise TexvisError(f"preview needs moderngl ({exc})") from None
    try:
        ctx = moderngl.create_context(standalone=True, backend="egl")
    except Exception as exc:
        raise TexvisError(f"cannot create a headless OpenGL context (EGL): {str(exc).splitlines()[0][:200]}; "
                          "on Debian/Ubuntu install libegl1 and libgl1-mesa-dri") from None
    if ctx.version_code < 330:
        ctx.release()
        raise TexvisError(f"OpenGL {ctx.version_code} is too old for the preview (3.3 needed)")
    return ctx
