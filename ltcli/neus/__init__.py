"""NeuS (Wang et al. 2021) volume rendering of a :class:`ltcli.fields.SurfaceField`, and its trainer.

``sampling``  — near/far on the bounding sphere, stratified samples, inverse-CDF sampling.
``renderer``  — hierarchical importance up-sampling and the logistic-CDF opacity render.
``model``     — field + learned sharpness s.
``schedule``  — warm-up + cosine learning-rate factor, cosine-annealing ratio.
``trainer``   — seeded, checkpointed, resumable training loop with validation.
"""
