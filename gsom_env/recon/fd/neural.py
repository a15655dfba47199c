"""Physics-constrained neural fundamental diagram (paper Sec. 4.2, DESIGN 2.6): a fully connected tanh network of min-max normalised
(rho, omega) (or rho alone) whose output times a speed scale is v. Loss L = L_d + p L_p,
p = 1000: L_d is the MSE on the training cells (a random 60 %), L_p is evaluated at 200 points
drawn uniformly (every epoch) in [0, rho_max] x [omega_min, omega_max]:

    L_p = mean(min(0, V)^2) + mean(max(0, 2 V_rho + rho V_rhorho)^2)

with derivatives by autograd. Besides the 200 random points, 20 points on the jam edge
rho = rho_max (spread over omega) enter every epoch: V falls towards 0 there and a small negative
dip, which a soft penalty at sparse random points leaves behind, is most likely there.
Inputs are min-max normalised over the data, x = (rho - rho_lo) / (rho_hi - rho_lo) (and
likewise omega), and the output is V~ = V / v_scale (v_scale = largest observed speed). The
penalty is computed in these variables: with D = rho_hi - rho_lo,
2 V_rho + rho V_rhorho = (v_scale / D) (2 V~_x + (rho / D) V~_xx), so the sign, which is the
constraint, is the same and the two loss terms are of comparable size. The penalty domain
[0, rho_max] (default rho_max = rho_hi) maps to x in [-rho_lo / D, (rho_max - rho_lo) / D]. Adam (learning rate
decaying exponentially from 3e-3 to 1e-4), full batch, seeded. After training the constraints
are checked on a dense grid (201 x 51): the fraction of points with V < 0 must be 0 and the fraction
where the flow is not concave (2 V_rho + rho V_rhorho > 0) below 1 %, else the report says the
training failed. E_FD = sqrt(mean(((V_hat - v) / v)^2)) (:mod:`.error`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "NeuralFD",
    "NeuralFDConfig",
    "FitReport",
    "fit_neural_fd",
    "constraint_check",
    "constraint_penalties",
    "validate_fd_data",
    "mlp",
]


def validate_fd_data(rho, v, omega=None, *, inputs: int = 1):
    """Check FD training data; raise ValueError naming the problem and the fix."""
    rho = np.asarray(rho, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    if rho.size == 0:
        raise ValueError("empty cells table: no (density, speed) pairs to fit; reconstruct cells with vehicles first")
    if rho.shape != v.shape:
        raise ValueError(f"density and speed have different lengths ({rho.size} vs {v.size})")
    for name, a in (("density", rho), ("speed", v)):
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"{name} contains NaN or inf in {int((~np.isfinite(a)).sum())} cells; drop empty cells "
                "(n_vehicles = 0) before fitting"
            )
    if np.any(rho < 0):
        raise ValueError("density must be >= 0")
    if np.ptp(rho) <= 0:
        raise ValueError(
            f"all cells have the same density {rho[0]:.6g} veh/m: a V(rho) curve cannot be fitted from a "
            "single density value; use cells from several densities"
        )
    if inputs == 2:
        if omega is None:
            raise ValueError("a two-input FD V(rho, omega) needs omega for every cell")
        omega = np.asarray(omega, dtype=np.float64).ravel()
        if omega.shape != rho.shape:
            raise ValueError(f"omega has {omega.size} values for {rho.size} cells")
        if not np.all(np.isfinite(omega)):
            raise ValueError(
                f"omega contains NaN or inf in {int((~np.isfinite(omega)).sum())} cells; drop cells "
                "without an attribute first"
            )
        if np.ptp(omega) <= 0:
            raise ValueError(
                f"omega has a range of zero width (all {omega[0]:.6g}): V(rho, omega) cannot use it; fit "
                "the one-input V(rho) instead (--inputs rho)"
            )
    return rho, v, omega


# ------------------------------------------------------------------------------------------------ neural
@dataclass
class NeuralFDConfig:
    """Neural FD settings; defaults are the paper's (3 x 50, 50 000 epochs, p = 1000, 200 points).

    Every field is a ``gsom-env fd fit --fd.<field>`` flag (help from its metadata)."""

    inputs: int = field(default=2, metadata={"help": "1: V(rho); 2: V(rho, omega)"})
    hidden_layers: int = field(default=3, metadata={"help": "hidden layers of the tanh MLP"})
    width: int = field(default=50, metadata={"help": "units per hidden layer"})
    epochs: int = field(default=50_000, metadata={"help": "full-batch Adam epochs (paper: 50 000)"})
    learning_rate: float = field(default=3e-3, metadata={"help": "Adam's initial learning rate"})
    penalty_weight: float = field(
        default=1000.0, metadata={"help": "p, the weight of the constraint penalty (V >= 0, d2Q/drho2 <= 0)"}
    )
    penalty_points: int = field(default=200, metadata={"help": "collocation densities of the penalty in [0, rho_max]"})
    train_fraction: float = field(default=0.6, metadata={"help": "share of the cells used for training (rest: test)"})
    seed: int = field(default=0, metadata={"help": "seed of the initial weights and of the train/test split"})
    rho_max_vpm: float | None = field(
        default=None,
        metadata={"help": "penalty and check domain [0, rho_max] (veh/m); default: the largest density seen"},
    )
    learning_rate_final_factor: float = field(
        default=0.03, metadata={"help": "Adam's rate decays exponentially to this fraction of the initial rate"}
    )


@dataclass
class FitReport:
    """What training did: losses, errors, the constraint check, and whether it passed."""

    train_error_pct: float = float("nan")
    test_error_pct: float = float("nan")
    n_train: int = 0
    n_test: int = 0
    final_data_loss: float = float("nan")
    final_penalty: float = float("nan")
    neg_speed_fraction: float = float("nan")
    nonconcave_fraction: float = float("nan")
    ok: bool = False
    message: str = ""
    loss_history: list = field(default_factory=list)

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("loss_history")
        return d


def _torch():
    import torch

    return torch


def mlp(inputs: int, hidden_layers: int, width: int):
    torch = _torch()
    layers, d = [], inputs
    for _ in range(hidden_layers):
        layers += [torch.nn.Linear(d, width), torch.nn.Tanh()]
        d = width
    layers.append(torch.nn.Linear(d, 1))
    return torch.nn.Sequential(*layers)


class NeuralFD:
    """A trained neural FD: callable V(rho, omega) on numpy arrays; ``save``/``load`` to one file."""

    kind = "neural"

    def __init__(self, model, cfg: NeuralFDConfig, norm: dict, report: FitReport | None = None):
        self.model = model
        self.config = cfg
        self.norm = norm
        self.report = report or FitReport()
        self.inputs = cfg.inputs
        self.rho_max_vpm = float(norm["rho_max"])
        self.omega_range = (float(norm["omega_min"]), float(norm["omega_max"])) if cfg.inputs == 2 else None

    def _x(self, rho, omega):
        torch = _torch()
        rho = np.asarray(rho, dtype=np.float64)
        cols = [(rho - self.norm["rho_lo"]) / (self.norm["rho_hi"] - self.norm["rho_lo"])]
        if self.inputs == 2:
            if omega is None:
                raise ValueError("this FD is V(rho, omega): give omega")
            omega = np.broadcast_to(np.asarray(omega, dtype=np.float64), rho.shape)
            cols.append((omega - self.norm["omega_min"]) / (self.norm["omega_max"] - self.norm["omega_min"]))
        return torch.as_tensor(np.stack([np.ravel(c) for c in np.broadcast_arrays(*cols)], axis=1), dtype=torch.float32)

    def __call__(self, rho, omega=None):
        torch = _torch()
        shape = np.broadcast(np.asarray(rho), np.asarray(0.0 if omega is None else omega)).shape
        rho_b = np.broadcast_to(np.asarray(rho, dtype=np.float64), shape)
        om_b = None if omega is None else np.broadcast_to(np.asarray(omega, dtype=np.float64), shape)
        with torch.no_grad():
            y = self.model(self._x(rho_b, om_b)).numpy().astype(np.float64).reshape(shape)
        return y * self.norm["v_scale"]

    def flow(self, rho, omega=None):
        return np.asarray(rho, dtype=np.float64) * self(rho, omega)

    def save(self, path) -> Path:
        """Write this FD to ``path`` in the safe format (safetensors + JSON; see :mod:`.io`)."""
        from .io import save_neural

        return save_neural(self, path)


def _tanh_mlp_layers(model):
    """The (Linear, Tanh, ..., Linear) layers of a network built by :func:`mlp`, else None."""
    torch = _torch()
    if not isinstance(model, torch.nn.Sequential):
        return None
    layers = list(model)
    if len(layers) % 2 != 1 or not isinstance(layers[-1], torch.nn.Linear):
        return None
    for i, layer in enumerate(layers[:-1]):
        if not isinstance(layer, torch.nn.Linear if i % 2 == 0 else torch.nn.Tanh):
            return None
    return layers


def _taylor_rho(layers, x, torch):
    """(V, dV/dx_rho, d2V/dx_rho^2) of a tanh MLP at inputs x, by forward propagation of the first
    and second derivative along the rho input (column 0).

    For a layer h = tanh(a), a = W z + b, with z' and z'' the derivatives of its input:
    a' = W z', a'' = W z'', h' = (1 - h^2) a', h'' = (1 - h^2) a'' - 2 h (1 - h^2) a'^2.
    Three passes of the same size as the forward one, instead of differentiating the backward
    graph twice; equal to the autograd derivatives (tests/recon/test_fd.py)."""
    first = layers[0]
    z = first(x)
    dz = first.weight[:, 0].expand_as(z)  # d(W x + b)/d x_rho: column 0 of W
    d2z = None  # the first pre-activation is linear in x
    for k in range(1, len(layers), 2):
        h = torch.tanh(z)
        s = 1.0 - h * h
        d2h = s * (d2z if d2z is not None else 0.0) - 2.0 * h * s * dz * dz
        dh = s * dz
        lin = layers[k + 1]
        z = lin(h)
        dz = dh @ lin.weight.T
        d2z = d2h @ lin.weight.T
    return z, dz, d2z


def _penalty_terms(model, x, rho_over_d, torch):
    """(mean min(0,V)^2, mean max(0, 2 V_x + (rho / D) V_xx)^2) at normalised inputs x (rho first)."""
    layers = _tanh_mlp_layers(model)
    if layers is not None:
        y, g, gg = _taylor_rho(layers, x.to(layers[0].weight.dtype), torch)
        rho_over_d = rho_over_d.to(y.dtype)
    else:
        x = x.clone().requires_grad_(True)
        y = model(x)
        g = torch.autograd.grad(y.sum(), x, create_graph=True)[0][:, :1]
        if g.requires_grad:
            gg = torch.autograd.grad(g.sum(), x, create_graph=True, allow_unused=True)[0]
            gg = torch.zeros_like(g) if gg is None else gg[:, :1]
        else:  # V linear in rho: no second derivative
            gg = torch.zeros_like(g)
    c = 2.0 * g + rho_over_d * gg
    return torch.clamp(y, max=0.0).pow(2).mean(), torch.clamp(c, min=0.0).pow(2).mean(), y, c


def _penalty_domain(norm: dict) -> tuple[float, float, float]:
    """Normalised rho interval of [0, rho_max] and rho_lo / D."""
    d = norm["rho_hi"] - norm["rho_lo"]
    return -norm["rho_lo"] / d, (norm["rho_max"] - norm["rho_lo"]) / d, norm["rho_lo"] / d


EDGE_POINTS = 20


def constraint_penalties(fn, rho_norm, rho_over_d=None) -> tuple[float, float]:
    """The two penalty terms of L_p for any torch-differentiable ``fn`` of normalised inputs.

    ``rho_norm`` is an (n, d) tensor of normalised inputs (rho first); ``rho_over_d`` defaults to
    the first column (data normalised by rho itself). Returns (negativity, non-concavity)."""
    torch = _torch()
    x = torch.as_tensor(rho_norm, dtype=torch.float64)
    r = x[:, :1] if rho_over_d is None else torch.as_tensor(rho_over_d, dtype=torch.float64)
    neg, cc, _, _ = _penalty_terms(fn, x, r, torch)
    return float(neg.detach()), float(cc.detach())


def constraint_check(fd: NeuralFD, n_rho: int = 201, n_omega: int = 51) -> tuple[float, float]:
    """Fractions of a dense grid over [0, rho_max] x [omega_min, omega_max] with V < 0 and with
    non-concave flow (2 V_rho + rho V_rhorho > 0)."""
    torch = _torch()
    a, b, off = _penalty_domain(fd.norm)
    r = np.linspace(a, b, n_rho)
    if fd.inputs == 2:
        rr, ww = np.meshgrid(r, np.linspace(0.0, 1.0, n_omega), indexing="ij")
        x = np.stack([rr.ravel(), ww.ravel()], axis=1)
    else:
        x = r[:, None]
    x = torch.as_tensor(x, dtype=torch.float32)
    _, _, y, c = _penalty_terms(fd.model, x, x[:, :1] + off, torch)
    y = y.detach().numpy().ravel()
    c = c.detach().numpy().ravel()
    tol = 1e-6 * max(1.0, float(np.abs(c).max()))
    return float(np.mean(y < 0)), float(np.mean(c > tol))


def fit_neural_fd(
    rho,
    v,
    omega=None,
    cfg: NeuralFDConfig | None = None,
    *,
    progress: bool = True,
    train_mask: np.ndarray | None = None,
) -> NeuralFD:
    """Train a physics-constrained neural FD on cells (rho veh/m, v m/s, omega).

    ``train_mask`` overrides the random ``train_fraction`` split (e.g. a density or time split).
    Several FDs at once: :func:`gsom_env.recon.fd.batch.fit_neural_fds` (the same training).
    """
    from .batch import FDJob, fit_neural_fds

    return fit_neural_fds([FDJob(rho, v, omega, cfg, train_mask)], progress=progress)[0]
