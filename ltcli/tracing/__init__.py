"""Ray tracing on SDFs and meshes: L-Tracing light visibility (torch reference + Numba kernel),
its iteration bound, camera-ray surface finding, volume-integration and mesh baselines."""
