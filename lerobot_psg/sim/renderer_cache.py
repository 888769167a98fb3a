"""Recorder envs are cached per (mode, size) and own a MuJoCo renderer; close those GL contexts at exit."""

from __future__ import annotations


def close_cached_renderers(cache: dict) -> None:
    """Close the renderers of cached envs before interpreter teardown (avoids noisy EGL errors in __del__)."""
    for env in cache.values():
        try:
            if env._renderer is not None:
                env._renderer.close()
                env._renderer = None
        except Exception:  # best effort at exit: a context that is already gone needs no closing
            pass
    cache.clear()
