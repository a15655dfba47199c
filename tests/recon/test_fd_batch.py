import numpy as np
import pytest
import torch

from gsom_env.recon.fd import NeuralFDConfig, fit_neural_fd, mlp
from gsom_env.recon.fd.batch import FDJob, fit_neural_fds
from gsom_env.recon.fd.neural import _penalty_terms


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _job(seed, n=120, inputs=2, epochs=40):
    r = np.random.default_rng(seed)
    rho, om = r.uniform(0.02, 0.08, n), r.uniform(0.8, 1.2, n)
    v = om * 20.0 * (1 - rho / 0.15)
    return FDJob(rho, v, om if inputs == 2 else None, NeuralFDConfig(inputs=inputs, epochs=epochs, seed=seed))


def _weights(fd):
    return [t.detach().clone() for t in fd.model.state_dict().values()]


def test_forward_derivatives_equal_double_backward_autograd():
    torch.manual_seed(3)
    model = mlp(2, 3, 50).double()
    x = torch.rand(64, 2, dtype=torch.float64) * 2 - 0.5
    r = x[:, :1] * 0.8
    neg, cc, y, c = _penalty_terms(model, x, r, torch)
    xx = x.clone().requires_grad_(True)
    out = model(xx)
    g = torch.autograd.grad(out.sum(), xx, create_graph=True)[0][:, :1]
    gg = torch.autograd.grad(g.sum(), xx, create_graph=True)[0][:, :1]
    ref = 2 * g + r * gg
    torch.testing.assert_close(c, ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(y, out, rtol=0, atol=0)
    assert float(cc.detach()) == pytest.approx(float(torch.clamp(ref, min=0).pow(2).mean().detach()), rel=1e-12)


def test_a_job_does_not_depend_on_the_other_jobs_of_its_batch():
    a, b, c = _job(0), _job(1, n=90), _job(2, n=110, inputs=1)
    ab, ba = fit_neural_fds([a, b]), fit_neural_fds([b, a])
    for x, y in zip(_weights(ab[0]), _weights(ba[1])):  # its place in the batch does not matter
        assert torch.equal(x, y)
    # other partners, or none: the same training up to float32 rounding of the batched products
    grid = np.linspace(0.02, 0.08, 31)
    for other in (fit_neural_fds([c, a])[1], fit_neural_fd(a.rho, a.v, a.omega, a.cfg, progress=False)):
        assert max(float((x - y).abs().max()) for x, y in zip(_weights(ab[0]), _weights(other))) < 1e-6
        np.testing.assert_allclose(other(grid, 1.0), ab[0](grid, 1.0), rtol=1e-5)
    assert ab[0].report.train_error_pct == pytest.approx(fit_neural_fds([a, c])[0].report.train_error_pct, rel=1e-5)


def test_a_one_input_fd_trained_beside_two_input_ones_is_a_one_input_fd():
    one, two = fit_neural_fds([_job(5, inputs=1), _job(6)])
    assert one.inputs == 1 and one.model[0].weight.shape == (50, 1) and one.omega_range is None
    assert two.inputs == 2 and two.model[0].weight.shape == (50, 2)
    grid = np.linspace(0.02, 0.08, 31)
    alone = fit_neural_fd(*(lambda j: (j.rho, j.v, None, j.cfg))(_job(5, inputs=1)), progress=False)
    np.testing.assert_allclose(one(grid), alone(grid), rtol=1e-5)
    assert one.report.ok in (True, False) and len(one.report.loss_history) > 0


def test_jobs_with_different_training_settings_are_refused():
    a, b = _job(0), _job(1, epochs=41)
    with pytest.raises(ValueError, match="epochs"):
        fit_neural_fds([a, b])
    assert fit_neural_fds([]) == []
