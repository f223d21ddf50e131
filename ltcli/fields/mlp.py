"""The paper's field (supplementary §3.1, after NeuS/IDR): SDF MLP and radiance MLP.

SDF: 8 hidden layers x 256, skip connection concatenating the encoded input into the 4th
layer's output (scaled by 1/sqrt(2)), 8 positional-encoding frequencies, Softplus(beta=100),
geometric initialization (IDR, Atzmon & Lipman) to a sphere of radius ``init_radius``, weight
normalization. Output: sdf + a 256-wide feature. Radiance: 4 hidden layers x 256 (ReLU) on
[x, encoded view direction (4 frequencies), normal, feature] -> sigmoid RGB.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn.utils.parametrizations import weight_norm

from ltcli.fields.base import SurfaceField
from ltcli.fields.encoding import encoded_dim, frequency_encoding


class SDFMLP(nn.Module):
    """x (N, 3) -> (sdf (N,), feature (N, width)), geometric init to a sphere."""

    def __init__(self, n_layers: int = 8, width: int = 256, n_freqs: int = 8, skip_in: tuple[int, ...] = (4,),
                 init_radius: float = 0.5, softplus_beta: float = 100.0) -> None:
        super().__init__()
        self.n_freqs = n_freqs
        self.skip_in = skip_in
        d_in = encoded_dim(3, n_freqs)
        dims = [d_in] + [width] * n_layers + [1 + width]
        self.layers = nn.ModuleList()
        n_lin = len(dims) - 1
        for i in range(n_lin):
            out_dim = dims[i + 1] - d_in if (i + 1) in skip_in else dims[i + 1]
            lin = nn.Linear(dims[i], out_dim)
            with torch.no_grad():
                if i == n_lin - 1:
                    nn.init.normal_(lin.weight, mean=math.sqrt(math.pi) / math.sqrt(dims[i]), std=1e-4)
                    nn.init.constant_(lin.bias, -init_radius)
                else:
                    nn.init.normal_(lin.weight, 0.0, math.sqrt(2.0) / math.sqrt(out_dim))
                    nn.init.zeros_(lin.bias)
                    if i == 0 and n_freqs > 0:
                        lin.weight[:, 3:] = 0.0          # start from the raw coordinates only
                    elif i in skip_in and n_freqs > 0:
                        lin.weight[:, -(d_in - 3):] = 0.0
            self.layers.append(weight_norm(lin))
        self.act = nn.Softplus(beta=softplus_beta)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        inp = frequency_encoding(x, self.n_freqs)
        h = inp
        last = len(self.layers) - 1
        for i, lin in enumerate(self.layers):
            if i in self.skip_in:
                h = torch.cat([h, inp], dim=-1) / math.sqrt(2.0)
            h = lin(h)
            if i < last:
                h = self.act(h)
        return h[:, 0], h[:, 1:]


class RadianceMLP(nn.Module):
    """[x, PE(view dir), normal, feature] -> RGB in [0, 1] (IDR "idr" mode)."""

    def __init__(self, feature_dim: int, n_layers: int = 4, width: int = 256, n_freqs_view: int = 4) -> None:
        super().__init__()
        self.n_freqs_view = n_freqs_view
        d_in = 3 + encoded_dim(3, n_freqs_view) + 3 + feature_dim
        dims = [d_in] + [width] * n_layers + [3]
        self.layers = nn.ModuleList(weight_norm(nn.Linear(dims[i], dims[i + 1])) for i in range(len(dims) - 1))

    def forward(self, inputs: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        """``inputs`` (N, 6 + F): [x, normal, feature]; unit ``view_dirs`` (N, 3)."""
        h = torch.cat([inputs[:, :3], frequency_encoding(view_dirs, self.n_freqs_view), inputs[:, 3:]], dim=-1)
        for i, lin in enumerate(self.layers):
            h = lin(h)
            if i < len(self.layers) - 1:
                h = torch.relu(h)
        return torch.sigmoid(h)


class MLPField(SurfaceField):
    """The paper's configuration; gradients by autograd (double backward for the eikonal loss)."""

    def __init__(self, n_layers: int = 8, width: int = 256, n_freqs: int = 8, skip_in: tuple[int, ...] = (4,),
                 init_radius: float = 0.5, color_layers: int = 4, color_width: int = 256,
                 n_freqs_view: int = 4) -> None:
        super().__init__()
        self.sdf_net = SDFMLP(n_layers, width, n_freqs, skip_in, init_radius)
        self.feature_dim = width
        self.color_net = RadianceMLP(width, color_layers, color_width, n_freqs_view)

    def sdf_and_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.sdf_net(x)

    def sdf_gradient(self, x: torch.Tensor, *, create_graph: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        with torch.enable_grad():
            xg = x.detach().requires_grad_(True)
            sdf, feat = self.sdf_net(xg)
            (grad,) = torch.autograd.grad(sdf.sum(), xg, create_graph=create_graph)
        if not create_graph:
            sdf, feat, grad = sdf.detach(), feat.detach(), grad.detach()
        return sdf, grad, feat

    def shading_inputs(self, x: torch.Tensor, normals: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """[x, normal (the SDF gradient as is), SDF feature]."""
        return torch.cat([x, normals, features], dim=-1)

    def decode_radiance(self, inputs: torch.Tensor, view_dirs: torch.Tensor) -> torch.Tensor:
        return self.color_net(inputs, view_dirs)
