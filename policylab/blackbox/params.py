"""A flat parameter-vector view θ ∈ ℝ^dim of any ``nn.Module``.

Black-box optimizers search over one vector; networks keep their weights in named tensors.
:class:`ParamView` fixes the order (``module.named_parameters()``), the shapes and the offsets
once, then moves between the two in both directions:

    view = ParamView(policy)
    theta = view.get()                 # (dim,) float64 NumPy copy of the weights
    view.set(theta)                    # write θ back into the module, in place
    stacked = view.unflatten(thetas)   # (P, dim) → {name: (P, *shape)} for batched forwards

Only parameters are in θ (buffers are not searched over).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor, nn

__all__ = ["ParamView", "get_flat", "num_params", "set_flat"]


class ParamView:
    """The flat view of ``module``'s parameters (see the module docstring).

    Attributes:
        names: parameter names in θ order.
        shapes: their shapes.
        offsets: start index of each parameter in θ; ``offsets[i] + numels[i]`` is its end.
        dim: total number of scalars, ``len(θ)``.
    """

    def __init__(self, module: nn.Module) -> None:
        self.module = module
        self.names: list[str] = []
        self.shapes: list[tuple[int, ...]] = []
        self.numels: list[int] = []
        self.offsets: list[int] = []
        n = 0
        for name, p in module.named_parameters():
            self.names.append(name)
            self.shapes.append(tuple(p.shape))
            self.numels.append(p.numel())
            self.offsets.append(n)
            n += p.numel()
        self.dim = n

    def get(self) -> np.ndarray:
        """θ: the module's current parameters as a ``(dim,)`` float64 array (a copy)."""
        params = dict(self.module.named_parameters())
        if not self.names:
            return np.zeros(0)
        return torch.cat([params[k].detach().reshape(-1).double() for k in self.names]).numpy()

    def set(self, theta: np.ndarray | Tensor) -> None:
        """Write θ ``(dim,)`` into the module in place (cast to each parameter's dtype)."""
        theta = torch.as_tensor(np.asarray(theta) if not isinstance(theta, Tensor) else theta)
        if theta.shape != (self.dim,):
            raise ValueError(f"θ has shape {tuple(theta.shape)} but this view has dim "
                             f"{self.dim}; pass a ({self.dim},) vector")
        params = dict(self.module.named_parameters())
        with torch.no_grad():
            for name, shape, off, k in zip(self.names, self.shapes, self.offsets, self.numels):
                p = params[name]
                p.copy_(theta[off:off + k].reshape(shape).to(p.dtype))

    def unflatten(self, thetas: np.ndarray | Tensor,
                  dtype: torch.dtype = torch.float32) -> dict[str, Tensor]:
        """Stacked parameters for P members: θs ``(P, dim)`` → ``{name: (P, *shape)}``.

        The tensors are views into one ``dtype`` copy of ``thetas`` (no per-member copies).
        """
        t = torch.as_tensor(thetas, dtype=dtype)
        if t.ndim != 2 or t.shape[1] != self.dim:
            raise ValueError(f"thetas has shape {tuple(t.shape)} but this view needs "
                             f"(P, {self.dim}); stack one θ per row")
        P = t.shape[0]
        return {name: t[:, off:off + k].reshape(P, *shape)
                for name, shape, off, k in zip(self.names, self.shapes, self.offsets,
                                               self.numels)}

    def flatten(self, params: Mapping[str, Tensor]) -> Tensor:
        """The inverse of :meth:`unflatten`: ``{name: (P, *shape)}`` → ``(P, dim)``."""
        parts = [params[k].reshape(params[k].shape[0], -1) for k in self.names]
        return torch.cat(parts, dim=1)

    def __repr__(self) -> str:
        sizes = ", ".join(f"{n}{list(s)}" for n, s in zip(self.names, self.shapes))
        return f"ParamView(dim={self.dim}: {sizes})"


def get_flat(module: nn.Module) -> np.ndarray:
    """θ of ``module`` as a ``(dim,)`` float64 array (``ParamView(module).get()``)."""
    return ParamView(module).get()


def set_flat(module: nn.Module, theta: np.ndarray | Tensor) -> None:
    """Write θ ``(dim,)`` into ``module`` (``ParamView(module).set(theta)``)."""
    ParamView(module).set(theta)


def num_params(module: nn.Module) -> int:
    """dim of θ for ``module``."""
    return int(sum(math.prod(p.shape) for p in module.parameters()))
