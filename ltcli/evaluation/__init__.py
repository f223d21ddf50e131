"""Evaluation: result ``records`` (one per scene x method x table x metric), image-set
``scoring`` through ``ltcli.metrics``, ``tables`` in the supplementary's layout (methods x scenes
+ Avg; markdown, CSV, JSON) and ``plots`` (speed/accuracy Pareto, PSNR vs wall time)."""
