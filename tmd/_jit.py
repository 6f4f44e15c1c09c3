"""numba's ``njit``, applied when a kernel is first called, not when its module loads.

Importing numba costs about 0.2 s; a user who imports :mod:`tmd.study` to draw a
grid in the closed form, or the command line printing its help, should not pay it.
:func:`njit` marks a kernel; the first call of any kernel of a module compiles them
all (each module global that is a marked kernel becomes numba's dispatcher), so a
kernel that calls another finds a compiled function in the module's globals, as it
would have with ``numba.njit`` at import.
"""

from __future__ import annotations

import functools

__all__ = ["njit"]


def njit(**options):
    """Decorator: ``numba.njit(**options)(fn)``, done at the first call of a kernel
    of ``fn``'s module. The undecorated function stays reachable as ``.py_func``."""

    def mark(fn):
        @functools.wraps(fn)
        def first_call(*args, **kwargs):
            return _compile_module(fn.__globals__)[fn.__name__](*args, **kwargs)

        first_call.py_func = fn
        first_call._njit_options = options
        return first_call

    return mark


def _compile_module(module_globals: dict) -> dict:
    import numba

    for name, value in list(module_globals.items()):
        options = getattr(value, "_njit_options", None)
        if options is not None:
            module_globals[name] = numba.njit(**options)(value.py_func)
    return module_globals
