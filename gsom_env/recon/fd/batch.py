"""Training several physics-constrained neural FDs at once (the loop of :func:`fit_neural_fd`).

The networks of DESIGN 2.6 are small (3 x 50) and trained full batch on a few hundred cells, so
a training step on the CPU costs mostly the fixed overhead of each tensor operation, not
arithmetic. :func:`fit_neural_fds` therefore trains K independent FDs in one stacked network:
layer l holds the K weight matrices (K, d_in, d_out) and every operation is one batched matrix
product (``torch.baddbmm``) over them. Each FD keeps everything of its own: its data, its
normalisation, its initial weights (``torch.manual_seed(cfg.seed)`` then :func:`mlp`, as alone),
its penalty points (its own generator, seeded with its seed), its data loss averaged over its own
training cells; the optimiser (Adam) and the learning-rate schedule act element by element, so
FD k follows the same updates as when trained alone.

Batch independence: jobs are grouped by padded length (every job's cells are padded with zeros,
masked out of its loss, to the next power of two); a one-input FD is trained as a two-input
network whose second input is always 0 and whose weights for it start and stay at 0 (zero
gradient), which computes the one-input network. A job's place in its batch does not change its
result (bit for bit); other partners, or none, change it only by the float32 rounding of the
batched matrix products (at most 3e-8 in the weights after 40 epochs, measured; tested to 1e-6 in
the weights and 1e-5 relative in the speeds, tests/recon/test_fd_batch.py), as running on another
CPU would.

The first and second derivatives of V in rho that the concavity penalty needs come from forward
propagation along the rho input (see ``neural._taylor_rho``), one batched pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .error import fd_error_pct
from .neural import (
    EDGE_POINTS,
    FitReport,
    NeuralFD,
    NeuralFDConfig,
    _penalty_domain,
    _torch,
    constraint_check,
    mlp,
    validate_fd_data,
)

__all__ = ["FDJob", "fit_neural_fds"]

_SHARED = (
    "hidden_layers",
    "width",
    "epochs",
    "learning_rate",
    "penalty_weight",
    "penalty_points",
    "learning_rate_final_factor",
)


@dataclass
class FDJob:
    """One FD to fit: cells (rho veh/m, v m/s, omega or None), its config and optional train mask."""

    rho: np.ndarray
    v: np.ndarray
    omega: np.ndarray | None = None
    cfg: NeuralFDConfig | None = None
    train_mask: np.ndarray | None = None


@dataclass
class _Prepared:
    fd: NeuralFD
    rho: np.ndarray
    v: np.ndarray
    omega: np.ndarray | None
    train_mask: np.ndarray
    x: np.ndarray  # (n_train, inputs) normalised
    y: np.ndarray  # (n_train, 1) scaled speed


def _prepare(job: FDJob) -> _Prepared:
    torch = _torch()
    cfg = job.cfg or NeuralFDConfig()
    if cfg.inputs not in (1, 2):
        raise ValueError(f"inputs must be 1 (V(rho)) or 2 (V(rho, omega)), got {cfg.inputs}")
    rho, v, omega = validate_fd_data(job.rho, job.v, job.omega, inputs=cfg.inputs)
    rng = np.random.default_rng(cfg.seed)
    train_mask = job.train_mask
    if train_mask is None:
        train_mask = np.zeros(rho.size, dtype=bool)
        train_mask[rng.permutation(rho.size)[: max(2, int(round(cfg.train_fraction * rho.size)))]] = True
    train_mask = np.asarray(train_mask, dtype=bool)
    if train_mask.shape != rho.shape:
        raise ValueError(f"train_mask has {train_mask.size} values for {rho.size} cells")
    if train_mask.sum() < 2:
        raise ValueError("fewer than 2 training cells")
    norm = {
        "rho_lo": float(rho.min()),
        "rho_hi": float(rho.max()),
        "rho_max": float(cfg.rho_max_vpm or rho.max()),
        "v_scale": float(max(v.max(), 1e-3)),
        "omega_min": float(omega.min()) if omega is not None else 0.0,
        "omega_max": float(omega.max()) if omega is not None else 1.0,
    }
    torch.manual_seed(cfg.seed)
    fd = NeuralFD(mlp(cfg.inputs, cfg.hidden_layers, cfg.width), cfg, norm)
    x = fd._x(rho, omega).numpy()[train_mask]
    y = (v / norm["v_scale"]).astype(np.float32)[train_mask, None]
    return _Prepared(fd, rho, v, omega, train_mask, x, y)


def _bucket(n: int) -> int:
    return 1 << max(0, int(np.ceil(np.log2(max(n, 1)))))


def _stack(jobs: list[_Prepared], width_in: int):
    """Stacked (K, d_in, d_out) weights and (K, 1, d_out) biases of the jobs' initial networks."""
    torch = _torch()
    Ws, bs = [], []
    layers = [list(j.fd.model)[0::2] for j in jobs]
    for li in range(len(layers[0])):
        w_list, b_list = [], []
        for lay in layers:
            w = lay[li].weight.detach().T.clone()  # (d_in, d_out)
            if li == 0 and w.shape[0] < width_in:  # one-input FD: the unused input's weights are 0
                w = torch.cat([w, torch.zeros(width_in - w.shape[0], w.shape[1])], dim=0)
            w_list.append(w)
            b_list.append(lay[li].bias.detach().clone()[None, :])
        Ws.append(torch.stack(w_list).requires_grad_(True))
        bs.append(torch.stack(b_list).requires_grad_(True))
    return Ws, bs


def _forward(Ws, bs, x, torch):
    z = x
    for k in range(len(Ws) - 1):
        z = torch.tanh(torch.baddbmm(bs[k], z, Ws[k]))
    return torch.baddbmm(bs[-1], z, Ws[-1])


def _forward_taylor(Ws, bs, x, torch):
    """(V, dV/dx_rho, d2V/dx_rho^2) of the stacked networks at x (K, P, d_in)."""
    z = torch.baddbmm(bs[0], x, Ws[0])
    dz = Ws[0][:, :1, :].expand_as(z)
    d2z = None
    for k in range(1, len(Ws)):
        h = torch.tanh(z)
        s = 1.0 - h * h
        d2h = s * (d2z if d2z is not None else 0.0) - 2.0 * h * s * dz * dz
        dh = s * dz
        z = torch.baddbmm(bs[k], h, Ws[k])
        dz = torch.bmm(dh, Ws[k])
        d2z = torch.bmm(d2h, Ws[k])
    return z, dz, d2z


def _train_group(jobs: list[_Prepared], progress: bool, desc: str) -> None:
    torch = _torch()
    from tqdm.auto import tqdm

    cfg0 = jobs[0].fd.config
    K = len(jobs)
    width_in = 2
    n_pad = _bucket(max(j.x.shape[0] for j in jobs))
    X = np.zeros((K, n_pad, width_in), np.float32)
    Y = np.zeros((K, n_pad, 1), np.float32)
    M = np.zeros((K, n_pad, 1), np.float32)
    for k, j in enumerate(jobs):
        n = j.x.shape[0]
        X[k, :n, : j.x.shape[1]] = j.x
        Y[k, :n] = j.y
        M[k, :n] = 1.0
    X_t, Y_t, M_t = torch.as_tensor(X), torch.as_tensor(Y), torch.as_tensor(M)
    count = M_t.sum(dim=1, keepdim=True)  # (K, 1, 1)
    Ws, bs = _stack(jobs, width_in)
    params = [p for pair in zip(Ws, bs) for p in pair]
    opt = torch.optim.Adam(params, lr=cfg0.learning_rate)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda e: cfg0.learning_rate_final_factor ** (e / max(1, cfg0.epochs))
    )
    gens = [torch.Generator().manual_seed(j.fd.config.seed) for j in jobs]
    doms = [_penalty_domain(j.fd.norm) for j in jobs]
    n_pts = cfg0.penalty_points
    histories: list[list] = [[] for _ in jobs]
    every = max(1, cfg0.epochs // 200)
    P = np.zeros((K, n_pts + EDGE_POINTS, width_in), np.float32)
    R = np.zeros((K, n_pts + EDGE_POINTS, 1), np.float32)
    bar = tqdm(range(cfg0.epochs), desc=desc, disable=not progress, leave=False, mininterval=1.0)
    for epoch in bar:
        for k, (j, g, (a, b, off)) in enumerate(zip(jobs, gens, doms)):
            u = torch.rand((n_pts + EDGE_POINTS, j.fd.inputs), generator=g)
            u[:n_pts, 0] = a + (b - a) * u[:n_pts, 0]
            u[n_pts:, 0] = b
            P[k, :, : j.fd.inputs] = u.numpy()
            R[k, :, 0] = u[:, 0].numpy() + off
        opt.zero_grad()
        pred = _forward(Ws, bs, X_t, torch)
        l_d = (M_t * (pred - Y_t) ** 2).sum(dim=1, keepdim=True) / count  # (K, 1, 1)
        y, g1, g2 = _forward_taylor(Ws, bs, torch.as_tensor(P), torch)
        c = 2.0 * g1 + torch.as_tensor(R) * g2
        p_neg = torch.clamp(y, max=0.0).pow(2).mean(dim=1, keepdim=True)
        p_cc = torch.clamp(c, min=0.0).pow(2).mean(dim=1, keepdim=True)
        per = l_d + cfg0.penalty_weight * (p_neg + p_cc)
        per.sum().backward()
        opt.step()
        sched.step()
        if epoch % every == 0 or epoch == cfg0.epochs - 1:
            ld = l_d.detach().numpy().ravel()
            pen = (p_neg + p_cc).detach().numpy().ravel()
            for k in range(K):
                histories[k].append((epoch, float(ld[k]), float(pen[k])))
    # copy the trained weights back into each job's own network
    with torch.no_grad():
        for k, j in enumerate(jobs):
            lin = list(j.fd.model)[0::2]
            for li, layer in enumerate(lin):
                w = Ws[li][k].T
                layer.weight.copy_(w[:, : layer.weight.shape[1]])
                layer.bias.copy_(bs[li][k, 0])
            j.fd.report = FitReport(loss_history=histories[k])


def _finish(j: _Prepared) -> NeuralFD:
    fd = j.fd
    rep = fd.report
    hist = rep.loss_history
    rep.n_train, rep.n_test = int(j.train_mask.sum()), int((~j.train_mask).sum())
    rep.final_data_loss = hist[-1][1] if hist else float("nan")
    rep.final_penalty = hist[-1][2] if hist else float("nan")
    om, m = j.omega, j.train_mask
    rep.train_error_pct, _ = fd_error_pct(fd, j.rho[m], j.v[m], None if om is None else om[m])
    if (~m).any():
        rep.test_error_pct, _ = fd_error_pct(fd, j.rho[~m], j.v[~m], None if om is None else om[~m])
    rep.neg_speed_fraction, rep.nonconcave_fraction = constraint_check(fd)
    rep.ok = rep.neg_speed_fraction == 0.0 and rep.nonconcave_fraction < 0.01
    rep.message = (
        "constraints hold"
        if rep.ok
        else f"training FAILED the constraint check: V < 0 on {100 * rep.neg_speed_fraction:.2f} % and "
        f"non-concave flow on {100 * rep.nonconcave_fraction:.2f} % of the grid (must be 0 % and < 1 %)"
    )
    return fd


def fit_neural_fds(jobs: Sequence[FDJob], *, progress: bool = False) -> list[NeuralFD]:
    """Fit every job's FD (see the module docstring); the jobs must share the network size,
    epochs, learning rate and its decay and the penalty settings. Returns the FDs in job order."""
    prepared = [_prepare(j) for j in jobs]
    if not prepared:
        return []
    c0 = prepared[0].fd.config
    for p in prepared[1:]:
        diff = [k for k in _SHARED if getattr(p.fd.config, k) != getattr(c0, k)]
        if diff:
            raise ValueError(f"fit_neural_fds: jobs differ in {diff}; fit them in separate calls")
    groups: dict[int, list[int]] = {}
    for i, p in enumerate(prepared):
        groups.setdefault(_bucket(p.x.shape[0]), []).append(i)
    for idx in groups.values():
        desc = f"neural FDs ({len(idx)} at once)" if len(idx) > 1 else f"neural FD ({prepared[idx[0]].fd.inputs} input)"
        _train_group([prepared[i] for i in idx], progress, desc)
    return [_finish(p) for p in prepared]
