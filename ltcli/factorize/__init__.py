"""Factorization of surface radiance into albedo, specular BRDF and a lat-long light
(stage 2 of the paper): ``samples`` (the per-pixel surface data), ``models`` (networks),
``losses``, ``train`` (the optimization loop), ``select`` (``--brdf auto``)."""
