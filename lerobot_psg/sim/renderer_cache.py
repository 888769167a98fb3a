"""Rendering settings and GL cleanup shared by the sims: "cheap shading", and freeing every GL context the sims
made before the interpreter exits."""

from __future__ import annotations

import atexit
import weakref


def apply_cheap_shading(model) -> None:
    """No shadows, no multisampling: the fast envs' look (and speed). `model` is a MuJoCo MjModel (raw or
    dm_control's wrapper); call it before the first render."""
    model.light_castshadow[:] = 0
    model.vis.quality.offsamples = 0


def free_rendering_contexts(physics) -> None:
    """Free a dm_control physics' EGL/OpenGL contexts now; it makes new ones if it renders again."""
    with physics._contexts_lock:
        if physics._contexts:
            physics._free_rendering_contexts()


def close_cached_renderers(cache: dict) -> None:
    """Close the `mujoco.Renderer`s of cached envs (each env keeps its own in `_renderer`)."""
    for env in cache.values():
        try:
            if env._renderer is not None:
                env._renderer.close()
                env._renderer = None
        except Exception:  # best effort at exit: a context that is already gone needs no closing
            pass
    cache.clear()


# What the sims rendered with: dm_control physics (the ALOHA envs), caches of envs that hold a mujoco.Renderer
# (OGBench cube, Fetch), and the close functions of sims that free their own contexts (LIBERO's robosuite envs).
# Weak, so that an env dropped early frees its contexts itself.
_DM_CONTROL_PHYSICS: weakref.WeakSet = weakref.WeakSet()
_RENDERER_CACHES: list[dict] = []
_CLOSERS: list = []


def _free_all_at_exit() -> None:
    for physics in list(_DM_CONTROL_PHYSICS):
        try:
            free_rendering_contexts(physics)
        except Exception:  # noqa: BLE001 - at exit, nothing is left to report to
            pass
    for cache in _RENDERER_CACHES:
        close_cached_renderers(cache)
    for close in _CLOSERS:
        try:
            close()
        except Exception:  # noqa: BLE001 - at exit, nothing is left to report to
            pass


def free_before_exit(*, physics=None, cache: dict | None = None, close=None) -> None:
    """Free these GL contexts at interpreter exit, before any EGL display is terminated. Call it right after a
    context is made (a dm_control physics' first render, a new mujoco.Renderer).

    dm_control and mujoco.egl each register exit hooks when they make their first context, and mujoco's terminates
    the EGL display that both libraries share in one process. A context freed after that fails with an EGLError
    traceback at exit (after the tests, after lerobot-eval, after a recording that used two sims). atexit runs the
    last-registered hook first, so this one hook is moved to the end of the queue at every call: it then runs before
    every hook those libraries registered so far. robosuite (LIBERO) registers its own display's eglTerminate at its
    first context; ``close``: a function that closes such a sim's cached envs."""
    if physics is not None:
        _DM_CONTROL_PHYSICS.add(physics)
    if cache is not None and not any(c is cache for c in _RENDERER_CACHES):
        _RENDERER_CACHES.append(cache)
    if close is not None and close not in _CLOSERS:
        _CLOSERS.append(close)
    atexit.unregister(_free_all_at_exit)
    atexit.register(_free_all_at_exit)
