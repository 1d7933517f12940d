"""The differentiable food model (course notes chapter 2 sections 3-4, lighting chapter sections 3-4).

One module per seed concept: ``scatter`` (uniform-tint voxel scatter and diffuse softening),
``blend`` (smooth max of diffuse and scatter), ``gummi`` (Gummi light through thickness maps),
``cards`` (reflection cards, coat, small specular), ``textures`` (procedural fields, albedo,
per-object jitter). ``static`` builds a photo's static data (one builder per term) and ``model`` assembles the
terms in ``shade``; ``settings`` names the render qualities.

    static = build_static(packet, scene, photo, presets, settings)   # numpy, once per photo
    image = shade(params, static)                                    # (H, W, 3) float32, pure JAX
"""
from ..geometry.lights import Quality
from .settings import QUALITIES, RenderSettings
from .model import TERMS, preset_params, resolve, shade, shade_jit, shade_points, shade_terms, stack_params
from .static import (OPTIONAL_TERMS, ScatterGroup, StaticPhoto, build_static, camera_coverage, coverage_views, raster_plan, coverage, gbuffer, lobes_of_keys,
                     real_points, terms_of_keys, unpadded, used_lobes, used_terms)

__all__ = ["OPTIONAL_TERMS", "terms_of_keys", "used_terms", "lobes_of_keys", "used_lobes", "TERMS", "QUALITIES", "Quality", "RenderSettings", "ScatterGroup", "StaticPhoto", "build_static", "camera_coverage", "coverage_views", "raster_plan", "coverage", "gbuffer", "real_points", "unpadded",
           "preset_params", "resolve", "shade", "shade_jit", "shade_points", "shade_terms", "stack_params"]
