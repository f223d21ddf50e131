"""Relighting: probe resolution and preparation (``probe``), exposure rules (``exposure``),
shading surface points under a light through ``ltcli.reflectance.shading`` (``render``), and the
views x probes contact sheet (``sheet``). ``stages/relight.py`` drives them."""
