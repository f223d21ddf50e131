"""Field representations: exact interpolation, analytic gradients, initializations, configs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ltcli.errors import LtraceError
from ltcli.fields import FieldConfig, build_field
from ltcli.fields.encoding import encoded_dim, frequency_encoding
from ltcli.fields.trilinear import trilerp


def _grid_of(fn, res: int | tuple[int, int, int]) -> torch.Tensor:
    """Table (Rx * Ry * Rz, C) of fn at the nodes u_a = i_a / (R_a - 1), flat order
    (ix * Ry + iy) * Rz + iz (``res``: R for a cube, or (Rx, Ry, Rz))."""
    shape = (res,) * 3 if isinstance(res, int) else res
    t = [torch.linspace(0, 1, r, dtype=torch.float64) for r in shape]
    u = torch.stack(torch.meshgrid(*t, indexing="ij"), -1).reshape(-1, 3)
    return fn(u)


def test_trilinear_reproduces_affine_functions_and_their_gradient():
    a = torch.tensor([[0.3, -1.2, 2.0], [1.0, 0.5, -0.7]], dtype=torch.float64)   # 2 channels
    b = torch.tensor([0.1, -0.4], dtype=torch.float64)
    table = _grid_of(lambda u: u @ a.T + b, 9)
    u = torch.rand(500, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    val, grad = trilerp(table, 9, u, with_grad=True)
    assert torch.allclose(val, u @ a.T + b, atol=1e-12)
    assert torch.allclose(grad, a[None].expand(500, 2, 3), atol=1e-10)


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_trilinear_on_a_box_grid_reproduces_affine_functions_and_their_gradient(backend):
    """Nodes per axis (5, 9, 3): the row order and each axis' own cell size must be right, or the
    affine function (exact for any trilinear interpolant) comes out wrong."""
    a = torch.tensor([[0.3, -1.2, 2.0]], dtype=torch.float64)
    table = _grid_of(lambda u: u @ a.T + 0.25, (5, 9, 3))
    u = torch.rand(400, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(9))
    val, grad = trilerp(table, (5, 9, 3), u, with_grad=True, backend=backend)
    assert torch.allclose(val, u @ a.T + 0.25, atol=1e-12)
    assert torch.allclose(grad, a[None].expand(400, 1, 3), atol=1e-10)
    with pytest.raises(ValueError, match="no grid"):
        trilerp(table, (5, 3, 9 + 1), u, with_grad=False, backend=backend)


def test_trilinear_gradient_matches_finite_differences_of_the_interpolant():
    g = torch.Generator().manual_seed(2)
    table = torch.randn(7 ** 3, 1, dtype=torch.float64, generator=g)
    u = 0.05 + 0.9 * torch.rand(200, 3, dtype=torch.float64, generator=g)
    _, grad = trilerp(table, 7, u, with_grad=True)
    h = 1e-7
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = h
        fd = (trilerp(table, 7, u + e, with_grad=False)[0] - trilerp(table, 7, u - e, with_grad=False)[0]) / (2 * h)
        assert torch.allclose(grad[:, 0, k], fd[:, 0], atol=1e-5)


def test_trilinear_clamps_outside_the_cube_with_zero_gradient_on_clamped_axes():
    table = _grid_of(lambda u: u[:, :1] + 2 * u[:, 1:2], 5)
    u = torch.tensor([[1.5, 0.5, 0.5], [0.25, -0.3, 0.5]], dtype=torch.float64)
    val, grad = trilerp(table, 5, u, with_grad=True)
    assert torch.allclose(val[:, 0], torch.tensor([1.0 + 1.0, 0.25 + 0.0], dtype=torch.float64))
    assert grad[0, 0, 0] == 0 and grad[0, 0, 1] == pytest.approx(2.0)
    assert grad[1, 0, 1] == 0 and grad[1, 0, 0] == pytest.approx(1.0)


def test_frequency_encoding_values_and_width():
    x = torch.tensor([[0.5, -1.0, 2.0]])
    e = frequency_encoding(x, 3)
    assert e.shape == (1, encoded_dim(3, 3)) == (1, 21)
    assert torch.allclose(e[0, 3:6], torch.sin(x[0]))
    assert torch.allclose(e[0, -3:], torch.cos(4 * x[0]))


def _random_points(n: int, seed: int = 0) -> torch.Tensor:
    return 1.6 * torch.rand(n, 3, generator=torch.Generator().manual_seed(seed)) - 0.8


def test_grid_field_starts_as_the_exact_sphere_prior():
    f = build_field(FieldConfig(kind="grid", sdf_resolutions=(8, 16), color_resolutions=(8,), init_radius=0.4))
    x = _random_points(300)
    sdf, grad, feat = f.sdf_gradient(x, create_graph=False)
    r = x.norm(dim=-1)
    assert torch.allclose(sdf, r - 0.4, atol=1e-6)
    assert torch.allclose(grad, x / r[:, None], atol=1e-6)
    assert feat.shape == (300, 0)
    rgb = f.radiance(x, grad, torch.nn.functional.normalize(x, dim=-1), feat)
    assert rgb.shape == (300, 3) and bool(((rgb > 0) & (rgb < 1)).all())


def test_grid_field_gradient_is_differentiable_without_double_backward():
    f = build_field(FieldConfig(kind="grid", sdf_resolutions=(8,), color_resolutions=(4,)))
    with torch.no_grad():
        f.sdf_levels[0].normal_(0, 0.05, generator=torch.Generator().manual_seed(3))
    x = _random_points(100, 1)
    _, grad, _ = f.sdf_gradient(x, create_graph=True)
    (grad.norm(dim=-1) - 1).square().mean().backward()
    assert f.sdf_levels[0].grad is not None and float(f.sdf_levels[0].grad.abs().sum()) > 0


def test_grid_field_coarse_to_fine_unlocks_levels_without_changing_the_field():
    f = build_field(FieldConfig(kind="grid", sdf_resolutions=(8, 16, 32), color_resolutions=(4,), coarse_to_fine=0.5))
    f.set_progress(0, 100)
    assert int(f.n_active) == 1
    with torch.no_grad():
        f.sdf_levels[0].add_(0.01)
    x = _random_points(50, 2)
    before = f.sdf(x)
    f.set_progress(25, 100)
    assert int(f.n_active) == 2
    f.set_progress(50, 100)
    assert int(f.n_active) == 3
    assert torch.allclose(f.sdf(x), before, atol=1e-7)     # new levels start at zero


@pytest.mark.parametrize("seed", [0, 1])
def test_paper_mlp_geometric_init_is_a_rough_sphere_of_the_init_radius(seed):
    torch.manual_seed(seed)
    f = build_field(FieldConfig(kind="mlp", init_radius=0.5))
    d = torch.nn.functional.normalize(torch.randn(2000, 3, generator=torch.Generator().manual_seed(seed)), dim=-1)
    with torch.no_grad():
        m = [float(f.sdf(r * d).mean()) for r in (0.2, 0.5, 0.8)]
    # IDR init: direction-averaged SDF ~ r - 0.5 (finite width adds per-direction noise)
    assert m[0] < -0.05 and abs(m[1]) < 0.15 and m[2] > 0.15


def test_mlp_field_gradient_is_autograd_exact():
    torch.manual_seed(0)
    f = build_field(FieldConfig(kind="mlp", mlp_layers=4, mlp_width=64, mlp_skip=(2,), color_layers=2,
                                color_width=32, init_radius=0.5)).double()
    x = _random_points(200, 3).double()
    sdf, grad, feat = f.sdf_gradient(x, create_graph=False)
    assert feat.shape == (200, 64) and sdf.shape == (200,)
    h = 1e-6
    for k in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[k] = h
        fd = (f.sdf(x + e) - f.sdf(x - e)) / (2 * h)
        assert torch.allclose(grad[:, k], fd, atol=1e-5)


def test_paper_mlp_has_the_published_shape():
    torch.manual_seed(0)
    f = build_field(FieldConfig(kind="mlp"))
    lins = f.sdf_net.layers
    assert len(lins) == 9                                         # 8 hidden layers + output
    d_in = encoded_dim(3, 8)
    assert lins[0].weight.shape == (256, d_in)
    assert lins[3].weight.shape == (256 - d_in, 256)               # makes room for the skip into layer 4
    assert lins[4].weight.shape == (256, 256)
    assert lins[-1].weight.shape == (257, 256)
    assert len(f.color_net.layers) == 5
    assert math.isclose(f.sdf_net.act.beta, 100.0)


def test_field_config_round_trip_and_errors():
    cfg = FieldConfig(kind="grid", sdf_resolutions=(16, 32))
    assert FieldConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(LtraceError, match="unknown field kind"):
        build_field(FieldConfig(kind="hash"))
    with pytest.raises(LtraceError, match="aabb"):
        build_field(FieldConfig(kind="grid", aabb=((0, 0, 0), (1, -1, 1))))
    with pytest.raises(LtraceError, match="unknown field config keys"):
        FieldConfig.from_dict({"kind": "grid", "bogus": 1})


@pytest.mark.parametrize("shape", [(4, 4, 4), (3, 5, 4)])
@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_trilinear_table_gradient_of_value_and_spatial_gradient_passes_gradcheck(backend, shape):
    g = torch.Generator().manual_seed(3)
    table = torch.randn(math.prod(shape), 2, dtype=torch.float64, generator=g, requires_grad=True)
    u = torch.cat([torch.rand(30, 3, dtype=torch.float64, generator=g), torch.tensor([[1.2, 0.5, -0.1]],
                                                                                     dtype=torch.float64)])
    wv, wg = torch.randn(31, 2, dtype=torch.float64, generator=g), torch.randn(31, 2, 3, dtype=torch.float64, generator=g)

    def loss(t):
        val, grad = trilerp(t, shape, u, with_grad=True, backend=backend)
        return (val * wv).sum() + (grad * wg).sum() + grad.square().sum()

    assert torch.autograd.gradcheck(loss, (table,))


def test_trilinear_numba_and_torch_backends_agree():
    g = torch.Generator().manual_seed(4)
    table = torch.randn(9 ** 3, 3, dtype=torch.float64, generator=g)
    u = torch.rand(300, 3, dtype=torch.float64, generator=g) * 1.2 - 0.1
    a, b = trilerp(table, 9, u, with_grad=True, backend="torch"), trilerp(table, 9, u, with_grad=True, backend="numba")
    assert torch.allclose(a[0], b[0], atol=1e-12) and torch.allclose(a[1], b[1], atol=1e-10)


def test_trilinear_numba_on_a_float32_table_is_float32_and_accurate_to_float32():
    """The kernels compute in the table's type: a float32 table gives float32 values, gradients
    and table gradients within float32 rounding of the float64 interpolant."""
    g = torch.Generator().manual_seed(5)
    table = torch.randn(7 * 5 * 9, 2, dtype=torch.float64, generator=g)
    u = torch.rand(400, 3, dtype=torch.float64, generator=g) * 1.2 - 0.1
    w_val, w_grad = torch.randn(400, 2, dtype=torch.float64, generator=g), torch.randn(400, 2, 3, dtype=torch.float64, generator=g)
    out = {}
    for dtype in (torch.float64, torch.float32):
        t = table.to(dtype, copy=True).requires_grad_(True)
        val, grad = trilerp(t, (7, 5, 9), u.to(dtype), with_grad=True, backend="numba")
        ((val * w_val.to(dtype)).sum() + (grad * w_grad.to(dtype)).sum()).backward()
        out[dtype] = (val, grad, t.grad)
    for lo, hi in zip(out[torch.float32], out[torch.float64]):
        assert lo.dtype == torch.float32
        assert torch.allclose(lo.double(), hi, rtol=1e-5, atol=1e-5 * float(hi.detach().abs().max()))


def test_grid_smoothness_closed_form_for_a_linear_level():
    """A level T = a * x (node world coordinate x, box [-1, 1]) scores its slope squared, (2a)^2
    in the unit-cube coordinates the differences are scaled to, on the whole level and on any
    random subset of cells alike."""
    from ltcli.fields.grid import GridField

    res, a = 17, 0.3
    field = GridField(torch.tensor([[-1.0] * 3, [1.0] * 3]), (res,), (8,))
    x = torch.linspace(-1.0, 1.0, res).view(res, 1, 1).expand(res, res, res).reshape(-1, 1)
    field.sdf_levels[0].data.copy_(a * x)
    assert float(field.smoothness().detach()) == pytest.approx((2 * a) ** 2, rel=1e-5)
    assert float(field.smoothness(torch.Generator().manual_seed(0), n_cells=64).detach()) == pytest.approx((2 * a) ** 2, rel=1e-5)


def test_second_order_grid_smoothness_is_zero_for_a_linear_level_and_closed_form_for_a_quadratic():
    """Order 2 scores the slope change between neighbouring nodes: nothing for T = a * x, and for
    T = a * x^2 (box [-1, 1], node spacing h = 2 / (R - 1)) the second difference 2 a h^2 times
    R - 1 along x only, squared, on the whole level and on random nodes alike."""
    from ltcli.fields.grid import GridField

    res, a = 17, 0.3
    field = GridField(torch.tensor([[-1.0] * 3, [1.0] * 3]), (res,), (8,))
    x = torch.linspace(-1.0, 1.0, res, dtype=torch.float64).view(res, 1, 1).expand(res, res, res).reshape(-1, 1)
    field.sdf_levels[0].data.copy_(a * x)
    assert float(field.smoothness(order=2).detach()) == pytest.approx(0.0, abs=1e-10)
    field.sdf_levels[0].data.copy_(a * x * x)
    h = 2.0 / (res - 1)
    expect = (2 * a * h * h * (res - 1)) ** 2
    assert float(field.smoothness(order=2).detach()) == pytest.approx(expect, rel=1e-5)
    assert float(field.smoothness(torch.Generator().manual_seed(0), n_cells=64, order=2).detach()) == \
        pytest.approx(expect, rel=1e-5)
    with pytest.raises(ValueError, match="order must be 1 or 2"):
        field.smoothness(order=3)


def test_grid_field_cubic_cells_shape_each_level_to_the_box():
    """A box 2 x 1 x 0.5 (world units): each level gets about (R - 1)^3 cells of equal edges, the
    field still starts as the sphere, and a linear level T = a . x scores the smoothness
    sum_k (a_k e_k)^2 (its slope in unit-cube coordinates) on the whole level and on random cells."""
    from ltcli.fields.grid import GridField

    lo, hi = torch.tensor([-1.0, -0.5, 0.0]), torch.tensor([1.0, 0.5, 0.5])
    field = GridField(torch.stack([lo, hi]), (9, 33), (17,), cubic_cells=True, coarse_to_fine=0.0)
    assert field.sdf_shapes == ((17, 9, 5), (65, 33, 17)) and field.color_shapes == ((33, 17, 9),)
    for shape in field.sdf_shapes + field.color_shapes:
        edges = (hi - lo) / (torch.tensor(shape) - 1)
        assert float(edges.max() / edges.min()) == pytest.approx(1.0)
    assert [p.shape[0] for p in field.sdf_levels] == [17 * 9 * 5, 65 * 33 * 17]
    x = lo + (hi - lo) * torch.rand(200, 3, generator=torch.Generator().manual_seed(2))
    sdf, _ = field.sdf_and_features(x)
    assert torch.allclose(sdf, x.norm(dim=-1) - 0.5, atol=1e-6)
    a = torch.tensor([0.3, -0.2, 0.5])
    for table, shape in zip(field.sdf_levels, field.sdf_shapes):
        nodes = _grid_of(lambda u: lo.double() + u * (hi - lo).double(), shape).float()
        table.data.copy_(nodes @ a[:, None])
    expect = 2 * float(((a * (hi - lo)) ** 2).sum())                       # two levels
    assert float(field.smoothness().detach()) == pytest.approx(expect, rel=1e-4)
    assert float(field.smoothness(torch.Generator().manual_seed(0), n_cells=64).detach()) == pytest.approx(expect, rel=1e-4)


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_trilinear_sparse_table_gradient_is_the_dense_one_on_the_touched_rows(backend):
    g = torch.Generator().manual_seed(5)
    u = torch.rand(40, 3, dtype=torch.float64, generator=g) * 0.3            # a corner of the cube
    wv, wg = torch.randn(40, 2, dtype=torch.float64, generator=g), torch.randn(40, 2, 3, dtype=torch.float64, generator=g)
    grads = []
    for sparse in (False, True):
        table = torch.randn(6 ** 3, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(6), requires_grad=True)
        val, grad = trilerp(table, 6, u, with_grad=True, sparse=sparse, backend=backend)
        ((val * wv).sum() + (grad * wg).sum()).backward()
        grads.append(table.grad)
    dense, sparse = grads
    assert sparse.is_sparse and not dense.is_sparse
    assert torch.allclose(sparse.to_dense(), dense, atol=1e-12)
    rows = sparse.coalesce().indices()[0]
    assert set(rows.tolist()) == set(dense.abs().sum(1).nonzero()[:, 0].tolist())
    assert rows.numel() <= 2 ** 3 * 8                                       # cells of [0, 0.3]^3 at 6^3 nodes


@pytest.mark.parametrize("shape", [(17, 17, 17), (11, 23, 7)])
@pytest.mark.parametrize("n_parts", [1, 2, 5, 40])
def test_trilinear_dense_backward_is_the_same_floats_for_any_number_of_parallel_parts(n_parts, shape):
    """The dense Numba backward splits the table into slabs of rows, one per thread: each row must
    still sum its terms in point order, so float32 results equal the serial kernel's bit for bit
    (clustered points leave some parts empty; points outside the cube are clamped)."""
    from ltcli.fields.trilinear_numba import trilerp_backward_dense, trilerp_backward_rows
    g = torch.Generator().manual_seed(8)
    u = torch.cat([torch.rand(3000, 3, generator=g) * 0.2 + 0.4,          # a cluster in a few slabs
                   torch.rand(1000, 3, generator=g) * 1.4 - 0.2]).numpy()  # all over, some outside
    gv, gg = torch.randn(4000, 3, generator=g).numpy(), torch.randn(4000, 3, 3, generator=g).numpy()
    n_rows = math.prod(shape)
    rows, vals = trilerp_backward_rows(np.full(n_rows, -1, np.int32), shape, u, gv, gg, True)
    serial = np.zeros((n_rows, 3), np.float32)
    serial[rows] = vals
    dense = np.zeros((n_rows, 3), np.float32)
    trilerp_backward_dense(dense, shape, u, gv, gg, True, n_parts)
    assert np.array_equal(dense, serial)
    # and it is the table gradient (the torch backend's, up to float32 rounding)
    table = torch.zeros(n_rows, 3, dtype=torch.float64, requires_grad=True)
    val, grad = trilerp(table, shape, torch.from_numpy(u).double(), with_grad=True, backend="torch")
    ((val * torch.from_numpy(gv).double()).sum() + (grad * torch.from_numpy(gg).double()).sum()).backward()
    assert np.allclose(dense, table.grad.numpy(), rtol=1e-4, atol=1e-3)


def test_grid_field_sparse_gradients_equal_the_dense_ones():
    """Render-like loss (SDF, its gradient, color, smoothness): same gradients either way, the
    tables at ``sparse_from`` resolution and above sparse."""
    g = torch.Generator().manual_seed(7)
    x = torch.rand(300, 3, generator=g) * 1.6 - 0.8
    d = torch.nn.functional.normalize(torch.randn(300, 3, generator=g), dim=-1)
    grads = []
    for sparse in (False, True):
        torch.manual_seed(0)
        f = build_field(FieldConfig(kind="grid", sdf_resolutions=(8, 16), color_resolutions=(6, 12),
                                    coarse_to_fine=0.0, sparse_from=12 if sparse else 0))
        for p in f.sdf_levels:
            p.data.normal_(0.0, 0.05, generator=torch.Generator().manual_seed(8))
        sdf, grad, feat = f.sdf_gradient(x, create_graph=True)
        rgb = f.radiance(x, grad, d, feat)
        loss = sdf.square().sum() + (grad.norm(dim=-1) - 1).square().sum() + rgb.sum() + f.smoothness(n_cells=50)
        loss.backward()
        grads.append([(p.grad, is_sparse) for p, _, _, is_sparse in f.table_parameters()])
    assert [s for _, s in grads[1]] == [False, True, False, True]          # the 12+ node levels
    for (dense, _), (sparse, is_sparse) in zip(*grads):
        assert sparse.is_sparse == is_sparse and not dense.is_sparse
        assert torch.allclose(sparse.to_dense() if is_sparse else sparse, dense, atol=1e-6)


def test_grid_field_loads_a_state_saved_before_color_levels_and_the_growth_cap():
    f = build_field(FieldConfig(kind="grid", sdf_resolutions=(4, 8), color_resolutions=(4,)))
    old = {k: v for k, v in f.state_dict().items() if k != "max_levels"}
    old["color_grid"] = torch.full_like(old.pop("color_levels.0"), 0.25)   # the single grid's old name
    g = build_field(FieldConfig(kind="grid", sdf_resolutions=(4, 8), color_resolutions=(4,)))
    g.load_state_dict(old)
    assert bool((g.color_levels[0] == 0.25).all()) and int(g.max_levels) == 2
