"""File I/O: images, EXR, light probes, meshes.

I/O conventions
---------------
- **Color spaces.** Everything inside ltrace is *linear* radiance (Rec.709 primaries). 8/16-bit
  files (PNG, JPEG) hold sRGB-encoded values (IEC 61966-2-1 piecewise curve, exact:
  ``images.srgb_to_linear`` / ``linear_to_srgb``); ``images.read_linear`` decodes them,
  ``images.write_png`` encodes linear input (clipped to [0, 1], rounded). EXR and Radiance HDR
  hold linear values, read and written as stored. Alpha is never sRGB-encoded.
- **Arrays.** Images are float32 (H, W, C), row 0 at the top, channels R, G, B[, A].
- **EXR channels.** One 2-D array per named channel (``exr.write_exr``); images use R, G, B[, A]
  (or Y); per-light-texel data uses ``vis.NNN`` with the texel index k = row * W + col of the
  light grid zero-padded to at least 3 digits (``exr.texel_channel_names``), so stored (sorted)
  name order is index order. Half
  (default) or float32, ZIP compression by default; header attributes named ``ltrace.*``
  (e.g. ``ltrace.light_h``) are int, float (32-bit) or str. Every EXR a stage writes as an image
  has a ``.png`` preview beside it (``exr.write_rgb_exr(preview=True)``).
- **Probe orientation.** Lat-long, 2:1, +Z up, row 0 = zenith, the image centre faces +X and
  u = 0.25 faces +Y: ``ltcli/lights.py``, the Blender / Poly Haven convention.
  ``probes.rotate_probe(img, +90)`` turns content that faced +X to face +Y.
- **Errors.** Missing, truncated or garbled files and invalid arrays raise ``LtraceError`` with a
  one-line message naming the path; writers are atomic (temp file + rename).
"""
