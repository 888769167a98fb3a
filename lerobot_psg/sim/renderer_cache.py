"""Rendering settings and GL cleanup shared by the sims: "cheap shading", and closing the renderers of cached
recorder envs at exit."""

from __future__ import annotations


def apply_cheap_shading(model) -> None:
    """No shadows, no multisampling: the fast envs' look (and speed). `model` is a MuJoCo MjModel (raw or
    dm_control's wrapper); call it before the first render."""
    model.light_castshadow[:] = 0
    model.vis.quality.offsamples = 0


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
