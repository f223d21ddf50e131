"""Reflectance: Rusinkiewicz coordinates, analytic lobes, MERL tables, the shading integral,
and the learned BRDF prior (``prior``, trained by ``ltrace pretrain-brdf``)."""
