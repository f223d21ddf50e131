"""ltrace: multi-view images to a relightable model (NeuS surface, L-Tracing visibility,
albedo/BRDF/light factorization, relighting, evaluation)."""

__version__ = "0.1.0"
