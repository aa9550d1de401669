

def test_a_perturbation_of_a_box_state_is_smooth_in_both_directions_with_its_rms():
    """PerturbedState of an (N_y, N_x) state: noise in |k_x|, |k_y| <= max_mode only, mean zero, RMS exact."""
    import torch

    from ks_torchrl.plant.initial import PerturbedState

    base = torch.randn(16, 24, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    base = base - base.mean()
    x = PerturbedState(base, amplitude=0.5, max_mode=3).sample(4, torch.Generator().manual_seed(0))
    assert x.shape == (4, 16 * 24)
    noise = x.reshape(4, 16, 24) - base
    assert torch.allclose(noise.pow(2).mean((-2, -1)).sqrt(), torch.full((4,), 0.5, dtype=torch.float64))
    spec = torch.fft.fft2(noise).abs()
    ky, kx = torch.fft.fftfreq(16, 1 / 16).abs(), torch.fft.fftfreq(24, 1 / 24).abs()
    outside = (ky[:, None] > 3) | (kx[None, :] > 3)
    assert spec[:, outside].max() < 1e-10 and spec[:, ~outside].max() > 1.0
    assert noise.mean((-2, -1)).abs().max() < 1e-12
