"""SDF interface, analytic shapes and the grid SDF against independent truths."""

import numpy as np
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.sdf.analytic import (Box, Capsule, Difference, Intersection, Plane, Scaled, Shell, Sphere, Torus,
                                Transformed, Union, rotation_about, torus_box_scene)
from ltcli.sdf.grid import GridSDF

RNG = np.random.default_rng(0)


def _pts(n=300, r=1.0):
    return torch.as_tensor(RNG.uniform(-r, r, (n, 3)))


def _surface_samples_distance(surface_pts: np.ndarray, q: torch.Tensor) -> np.ndarray:
    """Unsigned distance from q to a dense sampling of the surface (independent truth)."""
    return torch.cdist(q, torch.as_tensor(surface_pts)).min(dim=1).values.numpy()


def test_sphere_box_torus_capsule_match_dense_surface_sampling():
    q = _pts(100)
    # sphere surface samples
    d = RNG.normal(size=(100000, 3))
    sph = 0.2 + 0.5 * d / np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(Sphere((0.2, 0.2, 0.2), 0.5)(q).abs().numpy(),
                               _surface_samples_distance(sph, q), atol=4e-3)
    # box surface samples: points on the 6 faces
    half = np.array([0.3, 0.2, 0.4])
    u = RNG.uniform(-1, 1, (150000, 3)) * half
    ax = RNG.integers(0, 3, 150000)
    u[np.arange(150000), ax] = np.sign(RNG.uniform(-1, 1, 150000)) * half[ax]
    np.testing.assert_allclose(Box((0, 0, 0), half)(q).abs().numpy(), _surface_samples_distance(u, q), atol=6e-3)
    # torus: parametric samples
    a, b = RNG.uniform(0, 2 * np.pi, (2, 150000))
    tor = np.stack([(0.4 + 0.12 * np.cos(b)) * np.cos(a), (0.4 + 0.12 * np.cos(b)) * np.sin(a), 0.12 * np.sin(b)], 1)
    np.testing.assert_allclose(Torus(major=0.4, minor=0.12)(q).abs().numpy(), _surface_samples_distance(tor, q),
                               atol=5e-3)
    # capsule: cylinder samples plus the two hemispherical caps
    A, B = np.array([-0.3, 0, 0]), np.array([0.3, 0.1, 0])
    ax_ = (B - A) / np.linalg.norm(B - A)
    e1 = np.cross(ax_, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax_, e1)
    s, ang = RNG.uniform(0, 1, 100000), RNG.uniform(0, 2 * np.pi, 100000)
    cyl = A + s[:, None] * (B - A) + 0.2 * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    dd = RNG.normal(size=(100000, 3))
    dd /= np.linalg.norm(dd, axis=1, keepdims=True)
    caps = np.where((dd @ ax_ < 0)[:, None], A + 0.2 * dd, B + 0.2 * dd)
    cap_pts = np.concatenate([cyl, caps])
    np.testing.assert_allclose(Capsule(A, B, 0.2)(q).abs().numpy(), _surface_samples_distance(cap_pts, q), atol=8e-3)


def test_exact_sdfs_have_unit_gradient_and_scaled_has_factor():
    q = _pts(500)
    for f in (Sphere(radius=0.4), Torus(), Capsule((0, 0, -0.2), (0, 0, 0.3), 0.1), Plane((1, 2, 3), 0.1),
              Transformed(Torus(), rotation_about((1, 1, 0), 33.0), (0.1, 0, 0))):
        g = torch.linalg.norm(f.gradient(q), dim=-1)
        np.testing.assert_allclose(g.numpy(), 1.0, atol=1e-9)
        assert f.lipschitz == 1.0
    sc = Scaled(Sphere(radius=0.4), 1.5)
    np.testing.assert_allclose(torch.linalg.norm(sc.gradient(q), dim=-1).numpy(), 1.5, atol=1e-9)
    assert sc.lipschitz == 1.5


def test_csg_and_shell_signs():
    a, b = Sphere((0, 0, 0), 0.5), Sphere((0.5, 0, 0), 0.5)
    x = torch.tensor([[-0.4, 0, 0], [0.25, 0, 0], [0.9, 0, 0], [0, 0.9, 0]], dtype=torch.float64)
    assert (Union(a, b)(x) < 0).tolist() == [True, True, True, False]
    assert (Intersection(a, b)(x) < 0).tolist() == [False, True, False, False]
    assert (Difference(a, b)(x) < 0).tolist() == [True, False, False, False]
    sh = Shell(Sphere(radius=0.5), 1e-4)
    y = torch.tensor([[0.5, 0, 0], [0.4, 0, 0], [0, 0, 0.50004]], dtype=torch.float64)
    assert (sh(y) < 0).tolist() == [True, False, True]
    # the scene of FEASIBILITY-KERNELS: box centre inside, origin of the torus tube inside
    sc = torus_box_scene()
    assert float(sc(torch.tensor([[0.5, -0.05, 0.05]], dtype=torch.float64))) < 0
    assert float(sc(torch.tensor([[-0.7, 0, 0]], dtype=torch.float64))) < 0


def test_grid_reproduces_linear_fields_exactly_and_bounds_outside():
    plane = Plane((0.3, -0.5, 0.8), 0.1)
    g = GridSDF.from_function(plane, res=17, bound=1.0)
    q = _pts(1000, 0.999)
    np.testing.assert_allclose(g(q).numpy(), plane(q).numpy(), atol=2e-6)
    # outside the box: a lower bound of the true distance of a shape inside the box
    sph = Sphere((0.1, 0, 0), 0.5)
    gs = GridSDF.from_function(sph, res=64, bound=1.0)
    far = torch.as_tensor(RNG.uniform(-3, 3, (2000, 3)))
    far = far[far.abs().max(dim=1).values > 1.0]
    assert bool((gs(far) <= sph(far) + 1e-5).all())
    assert bool((gs(far) >= 0.3 * sph(far)).all())
    # inside, away from the kink at the centre: trilinear error of a sphere at 64^3 is O(h^2)
    q = q[torch.linalg.norm(q - torch.tensor([0.1, 0, 0], dtype=q.dtype), dim=1) > 0.25]
    np.testing.assert_allclose(gs(q).numpy(), sph(q).numpy(), atol=1e-3)
    assert abs(gs.voxel - 2 / 63) < 1e-12


def test_grid_gradient_and_bad_input():
    gs = GridSDF.from_function(Sphere(radius=0.5), res=96, bound=1.0)
    d = torch.as_tensor(RNG.normal(size=(100, 3)))
    x = 0.5 * d / torch.linalg.norm(d, dim=1, keepdim=True)
    n = gs.normal(x.float())
    cos = (n.double() * x / 0.5).sum(-1)
    assert float(cos.min()) > 0.999
    with pytest.raises(LtraceError):
        GridSDF(np.zeros((4, 4, 5)))
    with pytest.raises(LtraceError):
        GridSDF(np.full((4, 4, 4), np.nan))
    with pytest.raises(LtraceError):
        Sphere(radius=-1)


def test_grid_above_the_threshold_is_int16_codes_with_one_scale():
    from ltcli.sdf.grid import QUANTIZE_ABOVE
    res = QUANTIZE_ABOVE + 2
    v = torch.as_tensor(RNG.uniform(-0.4, 0.9, (res, res, res)), dtype=torch.float32)
    g = GridSDF(v, bound=0.7)
    assert g.codes.dtype == torch.int16 and int(g.codes.abs().max()) == 32767
    assert abs(g.scale / (float(v.abs().max()) / 32767) - 1) < 1e-6
    assert float((g.values - v).abs().max()) <= 0.51 * g.scale  # the field at the samples: codes * scale
    assert GridSDF.from_function(Sphere(radius=0.5), res=QUANTIZE_ABOVE, bound=1.0).codes.dtype == torch.float32
    gi = GridSDF(v, bound=(res - 1) / 2)  # samples at integer coordinates: interpolation weights 0
    corners = torch.as_tensor(GridSDF.grid_points(res, gi.bound)[:: 997], dtype=torch.float32)
    assert torch.equal(gi(corners), gi.values.reshape(-1)[:: 997])  # integer-valued corners, then x scale
    h = g.to("cpu")
    assert torch.equal(h.codes, g.codes) and h.scale == g.scale
    x = torch.as_tensor(RNG.uniform(-0.7, 0.7, (500, 3)), dtype=torch.float32)
    assert torch.equal(h(x), g(x))
    ref = GridSDF(v[:QUANTIZE_ABOVE, :QUANTIZE_ABOVE, :QUANTIZE_ABOVE], bound=0.7)  # float32: unchanged
    assert ref.codes is ref.values and ref.scale == 1.0
