"""Tests for patrolbook.gradcam: the maps against hand and independent computations,
hook/mode hygiene, and the metrics on synthetic data with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from patrolbook import gradcam
from toy_actors import BrightnessActor

# --------------------------------------------------------------------------- test models


def _to_chw(obs):
    obs = torch.as_tensor(obs)
    return obs.permute(0, 3, 1, 2).to(torch.float32)


class TinyActor(nn.Module):
    """conv 2x2 stride 2 (3->2) -> GAP -> linear(2->1). Pixels are not rescaled."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 2, kernel_size=2, stride=2)
        self.fc = nn.Linear(2, 1)
        with torch.no_grad():
            k0 = torch.tensor([[1.0, 0.0], [0.0, -1.0]])
            k1 = torch.tensor([[0.5, 0.5], [0.0, 0.0]])
            self.conv.weight.copy_(torch.stack([torch.stack([k0, 0 * k0, 0 * k0]),
                                                torch.stack([0 * k1, k1, 0 * k1])]))
            self.conv.bias.copy_(torch.tensor([0.25, -1.0]))
            self.fc.weight.copy_(torch.tensor([[2.0, -3.0]]))
            self.fc.bias.copy_(torch.tensor([0.5]))

    @property
    def last_conv(self):
        return self.conv

    def pre_tanh(self, obs):
        return self.fc(self.conv(_to_chw(obs)).mean(dim=(2, 3)))

    def forward(self, obs):
        return torch.tanh(self.pre_tanh(obs))


class SmallCNN(nn.Module):
    """Realistic small actor with BatchNorm and Dropout (so eval mode matters)."""

    def __init__(self, inplace_relu: bool = False, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.conv1 = nn.Conv2d(3, 8, 3, stride=2, padding=1)
        self.bn1 = nn.BatchNorm2d(8)
        self.conv2 = nn.Conv2d(8, 16, 3, stride=2, padding=1)
        self.conv3 = nn.Conv2d(16, 16, 3, stride=2, padding=1)   # 16x16 -> 8x8 from 64x64
        self.relu3 = nn.ReLU(inplace=inplace_relu)
        self.drop = nn.Dropout(0.5)
        self.fc1 = nn.Linear(16 * 8 * 8, 32)
        self.fc2 = nn.Linear(32, 1)
        self.unused = nn.Linear(3, 3)                            # never called in forward
        with torch.no_grad():  # non-trivial running stats
            self.bn1.running_mean.uniform_(-0.2, 0.2)
            self.bn1.running_var.uniform_(0.5, 1.5)

    @property
    def last_conv(self):
        return self.conv3

    def features(self, obs):
        x = _to_chw(obs) / 255.0
        x = torch.relu(self.bn1(self.conv1(x)))
        x = torch.relu(self.conv2(x))
        return self.conv3(x)

    def head(self, a):
        h = self.relu3(a).flatten(1)
        return self.fc2(torch.relu(self.fc1(self.drop(h))))

    def pre_tanh(self, obs):
        return self.head(self.features(obs))

    def forward(self, obs):
        return torch.tanh(self.pre_tanh(obs))


def _frames(n, h=64, w=64, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(n, h, w, 3), dtype=np.uint8)


def _bilinear_np(m, out_h, out_w):
    """Reference bilinear upsampling, PyTorch's align_corners=False convention."""
    in_h, in_w = m.shape

    def coords(n_out, n_in):
        src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
        src = np.maximum(src, 0.0)
        i0 = np.floor(src).astype(int)
        i0 = np.minimum(i0, n_in - 1)
        i1 = np.minimum(i0 + 1, n_in - 1)
        return i0, i1, src - i0

    y0, y1, ly = coords(out_h, in_h)
    x0, x1, lx = coords(out_w, in_w)
    out = np.empty((out_h, out_w))
    for i in range(out_h):
        for j in range(out_w):
            top = (1 - lx[j]) * m[y0[i], x0[j]] + lx[j] * m[y0[i], x1[j]]
            bot = (1 - lx[j]) * m[y1[i], x0[j]] + lx[j] * m[y1[i], x1[j]]
            out[i, j] = (1 - ly[i]) * top + ly[i] * bot
    return out


# --------------------------------------------------------------------------- the map itself


def test_signed_map_equals_hand_computation():
    frame = np.arange(4 * 4 * 3, dtype=np.uint8).reshape(1, 4, 4, 3) % 7
    x = frame[0].astype(np.float64)                     # (4,4,3)
    # by hand: A0 = R[2i,2j] - R[2i+1,2j+1] + 0.25 ; A1 = 0.5 (G[2i,2j] + G[2i,2j+1]) - 1
    a0 = np.empty((2, 2))
    a1 = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            a0[i, j] = x[2 * i, 2 * j, 0] - x[2 * i + 1, 2 * j + 1, 0] + 0.25
            a1[i, j] = 0.5 * (x[2 * i, 2 * j, 1] + x[2 * i, 2 * j + 1, 1]) - 1.0
    # u = 2 mean(A0) - 3 mean(A1) + 0.5  =>  du/dA^k_ij = w_k / 4, alpha = (0.5, -0.75)
    alpha = np.array([2.0 / 4, -3.0 / 4])
    low = alpha[0] * a0 + alpha[1] * a1
    up = _bilinear_np(low, 4, 4)

    model = TinyActor()
    res = gradcam.gradcam_full(model, model.last_conv, frame)
    np.testing.assert_allclose(res.alpha[0], alpha, rtol=1e-6)
    np.testing.assert_allclose(res.maps_lowres[0], low, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(res.maps[0], up, rtol=1e-5, atol=1e-5)
    u = 2 * a0.mean() - 3 * a1.mean() + 0.5
    np.testing.assert_allclose(res.target[0], u, rtol=1e-5)
    assert res.maps.dtype == np.float32 and res.maps.shape == (1, 4, 4)
    np.testing.assert_array_equal(gradcam.gradcam(model, None, frame), res.maps)


class CellWeightedActor(nn.Module):
    """conv 1x1 (3->2) -> u = sum_kij W[k,i,j] A[k,i,j] + b: du/dA^k_ij = W[k,i,j] differs
    from cell to cell, so the spatial mean of the gradient is not any one cell's."""

    W = torch.tensor([[[1.0, -2.0], [0.5, 3.0]],
                      [[-1.0, 0.0], [2.0, -0.5]]])

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 2, kernel_size=1)
        with torch.no_grad():
            self.conv.weight.copy_(torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.5, 0.5]])[:, :, None, None])
            self.conv.bias.copy_(torch.tensor([0.1, -0.2]))

    @property
    def last_conv(self):
        return self.conv

    def pre_tanh(self, obs):
        a = self.conv(_to_chw(obs))                        # (B,2,2,2)
        return (a * self.W).sum(dim=(1, 2, 3)) + 0.3

    def forward(self, obs):
        return torch.tanh(self.pre_tanh(obs))


def test_channel_weights_are_the_spatial_mean_of_a_varying_gradient():
    frame = (np.arange(2 * 2 * 3, dtype=np.uint8).reshape(1, 2, 2, 3) * 5) % 11
    x = frame[0].astype(np.float64)
    a = np.stack([x[..., 0] + 0.1, 0.5 * (x[..., 1] + x[..., 2]) - 0.2])   # (2,2,2) by hand
    W = CellWeightedActor.W.numpy().astype(np.float64)
    alpha = W.mean(axis=(1, 2))                          # (0.625, 0.125): no cell has these
    assert not any(np.allclose(alpha, W[:, i, j]) for i in range(2) for j in range(2))
    low = np.tensordot(alpha, a, axes=1)
    res = gradcam.gradcam_full(CellWeightedActor(), None, frame)
    np.testing.assert_allclose(res.alpha[0], alpha, rtol=1e-6)
    np.testing.assert_allclose(res.maps_lowres[0], low, rtol=1e-5)
    np.testing.assert_allclose(res.target[0], (W * a).sum() + 0.3, rtol=1e-5)
    np.testing.assert_allclose(res.maps[0], low, rtol=1e-5)       # same size: no resampling


def _independent(model, frames):
    """Grad-CAM without hooks: differentiate u w.r.t. the conv3 output directly."""
    model.eval()
    a = model.features(torch.from_numpy(frames)).detach().requires_grad_(True)
    u = model.head(a)
    (g,) = torch.autograd.grad(u.sum(), a)
    alpha = g.mean(dim=(2, 3))
    cam = (alpha[:, :, None, None] * a).sum(1)
    up = torch.nn.functional.interpolate(cam[:, None], size=frames.shape[1:3],
                                         mode="bilinear", align_corners=False)[:, 0]
    return up.detach().numpy(), cam.detach().numpy()


def test_matches_independent_autograd_on_small_cnn():
    model = SmallCNN()
    frames = _frames(5)
    want, want_low = _independent(model, frames)
    res = gradcam.gradcam_full(model, model.last_conv, frames)
    tol = 1e-5 * np.abs(want_low).max()
    np.testing.assert_allclose(res.maps_lowres, want_low, rtol=1e-5, atol=tol)
    np.testing.assert_allclose(res.maps, want, rtol=1e-5, atol=tol)
    assert np.ptp(want) > 0.1 * np.abs(want).max()      # a non-trivial map


def test_batched_equals_per_frame_and_chunking():
    model = SmallCNN()
    model.train()  # BatchNorm would mix frames in train mode; gradcam must use eval
    frames = _frames(6, seed=1)
    batched = gradcam.gradcam(model, model.last_conv, frames)
    chunked = gradcam.gradcam(model, model.last_conv, frames, batch_size=4)
    single = np.concatenate([gradcam.gradcam(model, model.last_conv, frames[i:i + 1])
                             for i in range(len(frames))])
    np.testing.assert_allclose(batched, single, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(batched, chunked, rtol=1e-5, atol=1e-7)


def test_hooks_removed_also_after_exception():
    model = SmallCNN()
    gradcam.gradcam(model, model.last_conv, _frames(2))
    assert len(model.last_conv._forward_hooks) == 0

    def bad_target(x):
        model.pre_tanh(x)  # runs the hook, then fails
        raise RuntimeError("boom")

    model.train()
    with pytest.raises(RuntimeError, match="boom"):
        gradcam.gradcam(model, model.last_conv, _frames(2), target=bad_target)
    assert len(model.last_conv._forward_hooks) == 0
    assert all(m.training for m in model.modules())
    assert all(len(m._forward_hooks) == 0 for m in model.modules())


def test_inplace_relu_after_hooked_layer_does_not_corrupt_map():
    frames = _frames(3, seed=2)
    ref_model = SmallCNN(inplace_relu=False, seed=3)
    ip_model = SmallCNN(inplace_relu=True, seed=3)
    ref = gradcam.gradcam(ref_model, ref_model.last_conv, frames)
    got = gradcam.gradcam(ip_model, ip_model.last_conv, frames)
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-7)
    want = _independent(ref_model, frames)[0]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * np.abs(want).max())
    # the pitfall is real here: a naive hook keeping a reference sees the ReLU'd values
    with torch.no_grad():
        pre = ip_model.features(torch.from_numpy(frames)).clone()
    seen = []
    h = ip_model.last_conv.register_forward_hook(lambda m, i, o: seen.append(o))
    try:
        with torch.no_grad():
            ip_model.pre_tanh(torch.from_numpy(frames))
    finally:
        h.remove()
    assert (pre < 0).any() and not torch.equal(seen[0], pre)


def test_mode_requires_grad_and_param_grads_untouched():
    model = SmallCNN()
    model.train()
    model.fc2.eval()                     # mixed modes must come back exactly
    for p in model.conv1.parameters():
        p.requires_grad_(False)
    flags = {n: p.requires_grad for n, p in model.named_parameters()}
    modes = {n: m.training for n, m in model.named_modules()}
    bn_stats = model.bn1.running_mean.clone()
    gradcam.gradcam(model, model.last_conv, _frames(3))
    assert {n: p.requires_grad for n, p in model.named_parameters()} == flags
    assert {n: m.training for n, m in model.named_modules()} == modes
    assert all(p.grad is None for p in model.parameters())
    assert torch.equal(model.bn1.running_mean, bn_stats)    # eval: no BN update


def test_works_with_frozen_model_no_grad_and_inference_tensors():
    model = SmallCNN()
    frames = _frames(2, seed=4)
    want = gradcam.gradcam(model, model.last_conv, frames)
    model.requires_grad_(False)
    with torch.no_grad():
        got = gradcam.gradcam(model, "conv3", frames)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-8)
    with torch.inference_mode():
        t = torch.from_numpy(frames).clone()
    np.testing.assert_allclose(gradcam.gradcam(model, None, t), want, rtol=1e-6, atol=1e-8)


def test_bad_targets_and_layers_raise():
    model = SmallCNN()
    with pytest.raises(ValueError, match="one scalar per frame"):
        gradcam.gradcam(model, None, _frames(2), target=lambda x: model.pre_tanh(x).repeat(1, 2))
    with pytest.raises(RuntimeError, match="not called"):
        gradcam.gradcam(model, model.unused, _frames(2))
    with pytest.raises(ValueError, match="batched"):
        gradcam.gradcam(model, None, _frames(1)[0])
    assert all(len(m._forward_hooks) == 0 for m in model.modules())


class _Pair(nn.Module):
    def forward(self, x):
        return x, x


class PairActor(nn.Module):
    """Its hooked layer returns a tuple, not one (B,K,h,w) tensor."""

    def __init__(self):
        super().__init__()
        self.pair = _Pair()
        self.fc = nn.Linear(3, 1)

    def pre_tanh(self, obs):
        a, _ = self.pair(_to_chw(obs))
        return self.fc(a.mean(dim=(2, 3)))


def test_hook_errors_name_the_problem():
    model = SmallCNN()
    with pytest.raises(ValueError, match=r"^the hooked layer must output one \(B,K,h,w\) tensor, "
                                         r"got Tensor torch.Size\(\[2, 1\]\)$"):
        gradcam.gradcam(model, model.fc2, _frames(2))
    with pytest.raises(ValueError, match=r"^the hooked layer must output one \(B,K,h,w\) tensor, "
                                         r"got tuple $"):
        gradcam.gradcam(PairActor(), "pair", _frames(2))
    with pytest.raises(RuntimeError, match=r"^the hooked layer ran more than once in one target "
                                           r"evaluation; Grad-CAM needs a single A per frame$"):
        gradcam.gradcam(model, model.conv3, _frames(2),
                   target=lambda x: model.pre_tanh(x) + model.pre_tanh(x))
    with pytest.raises(RuntimeError, match=r"^the hooked layer was not called while computing "
                                           r"the target; is it part of the model's forward\?$"):
        gradcam.gradcam(model, model.unused, _frames(2))


def test_speed_up_slow_down_split_the_signed_map():
    m = np.array([[-2.0, 0.0], [1.5, -0.5]], dtype=np.float32)
    np.testing.assert_array_equal(gradcam.speed_up(m), [[0, 0], [1.5, 0]])
    np.testing.assert_array_equal(gradcam.slow_down(m), [[2, 0], [0, 0.5]])
    np.testing.assert_array_equal(gradcam.speed_up(m) - gradcam.slow_down(m), m)
    t = torch.from_numpy(m)
    for half, np_half in ((gradcam.speed_up, gradcam.speed_up(m)), (gradcam.slow_down, gradcam.slow_down(m))):
        out = half(t)                                     # torch in, torch out
        assert isinstance(out, torch.Tensor) and torch.equal(out, torch.from_numpy(np_half))
    g = torch.from_numpy(m).requires_grad_(True)            # and stays differentiable
    (gradcam.speed_up(g).sum() + 2 * gradcam.slow_down(g).sum()).backward()
    np.testing.assert_array_equal(g.grad.numpy(), np.where(m > 0, 1.0, np.where(m < 0, -2.0, 0.0)))


def test_real_actor_if_present():
    nets = pytest.importorskip("patrolbook.nets")
    actor = nets.Actor()
    frames = _frames(4, seed=5)
    res = gradcam.gradcam_full(actor, actor.last_conv, frames)
    assert res.maps.shape == (4, 64, 64)
    single = gradcam.gradcam(actor, actor.last_conv, frames[2:3])
    np.testing.assert_allclose(res.maps[2:3], single, rtol=1e-4, atol=1e-9)
    with torch.no_grad():
        u = actor.pre_tanh(torch.from_numpy(frames)).numpy().ravel()
    np.testing.assert_allclose(res.target, u, rtol=1e-5, atol=1e-7)
    assert len(actor.last_conv._forward_hooks) == 0


# --------------------------------------------------------------------------- display


def test_shared_vmax_and_overlay():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.array([[0.0, -3.0]])
    b = np.array([[2.0, 1.0]])
    assert gradcam.shared_vmax([a, b]) == 3.0
    assert gradcam.shared_vmax(np.zeros((2, 2))) == 1.0
    fig, axes = plt.subplots(1, 2)
    frame = np.zeros((1, 2, 3), np.uint8)
    im0 = gradcam.overlay(axes[0], frame, a, 3.0)
    im1 = gradcam.overlay(axes[1], frame, gradcam.speed_up(b), 3.0)
    assert im0.get_clim() == (-3.0, 3.0) and im1.get_clim() == (0.0, 3.0)
    gradcam.add_colorbar(fig, im0, axes)
    plt.close(fig)


# --------------------------------------------------------------------------- rank statistics


def test_rankdata_and_spearman_with_ties():
    np.testing.assert_array_equal(gradcam.rankdata([10, 20, 20, 5]), [2, 3.5, 3.5, 1])
    np.testing.assert_array_equal(gradcam.rankdata([1, 1, 1]), [2, 2, 2])
    # ranks x: 1, 2.5, 2.5, 4 ; y: 1, 3, 2, 4 -> cov 4.5, var 4.5 and 5 -> sqrt(0.9)
    assert gradcam.spearman([1, 2, 2, 3], [1, 3, 2, 4]) == pytest.approx(np.sqrt(0.9), abs=1e-12)
    assert gradcam.spearman([1, 2, 3], [10, 100, 1000]) == pytest.approx(1.0)
    assert gradcam.spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert np.isnan(gradcam.spearman([1, 1, 1], [1, 2, 3]))


# --------------------------------------------------------------------------- energy pointing


def test_energy_pointing_known_answer_and_counts():
    maps = np.zeros((4, 4, 4))
    masks = np.zeros((4, 4, 4), bool)
    masks[0, :2, :2] = True
    maps[0, :2, :2] = 1.0            # 4 on the mask
    maps[0, 3, 3] = 4.0              # 4 off the mask
    masks[1, 0, :2] = True
    maps[1, 0, :2] = 1.0             # 2 on the mask, nothing off it
    maps[2] = 1.0                    # frame 2: no people
    masks[3, 1, 1] = True            # frame 3: people, zero map
    r = gradcam.energy_pointing(maps, masks)
    assert (r.n_used, r.n_no_people, r.n_zero_map, r.n_frames) == (2, 1, 1, 4)
    assert r.share == pytest.approx(6 / 10)
    assert r.baseline == pytest.approx(6 / 32)
    assert r.ratio == pytest.approx(0.6 / (6 / 32))
    assert r.ratio_mass_weighted == pytest.approx(0.6 / ((8 * 0.25 + 2 * 0.125) / 10))


def test_energy_pointing_uniform_maps_and_edge_cases():
    masks = np.zeros((2, 4, 4), bool)
    masks[0, :2, :2] = True          # p = 1/4
    masks[1, 0, 0] = True            # p = 1/16
    maps = np.stack([np.full((4, 4), 5.0), np.full((4, 4), 1.0)])
    r = gradcam.energy_pointing(maps, masks)
    assert r.ratio_mass_weighted == pytest.approx(1.0)   # uniform = chance, whatever the mass
    empty = gradcam.energy_pointing(np.ones((3, 4, 4)), np.zeros((3, 4, 4), bool))
    assert empty.n_used == 0 and empty.n_no_people == 3 and np.isnan(empty.ratio)
    zero = gradcam.energy_pointing(np.zeros((2, 4, 4)), masks)
    assert zero.n_used == 0 and zero.n_zero_map == 2 and np.isnan(zero.ratio)
    with pytest.raises(ValueError, match="non-negative"):
        gradcam.energy_pointing(-np.ones((2, 4, 4)), masks)


# --------------------------------------------------------------------------- sanity check


def test_sanity_randomization():
    model = SmallCNN()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    rng_state = torch.random.get_rng_state()
    frames = _frames(4, seed=6)
    layers = ["unused", "fc2", "fc1", "conv3"]
    r = gradcam.sanity_randomization(model, frames, layers, seed=7)
    # the model and the global RNG are untouched
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert torch.equal(torch.random.get_rng_state(), rng_state)
    assert r.stages[0] == ["unused"] and r.stages[-1] == layers
    assert r.mean_rho[0] == pytest.approx(1.0)            # a layer the map does not use
    assert all(-1 <= v <= 1 for v in r.mean_rho) and r.n_nan == [0, 0, 0, 0]
    assert r.mean_rho[-1] < 0.9
    again = gradcam.sanity_randomization(model, frames, layers, seed=7)
    assert again.mean_rho == r.mean_rho
    with pytest.raises(KeyError):
        gradcam.sanity_randomization(model, frames, ["nope"], seed=0)


# --------------------------------------------------------------------------- intervention


def test_intervention_corr_sign_convention():
    r = gradcam.intervention_corr([0.3, 0.2, 0.1], [-3.0, -2.0, -1.0])
    assert r.rho == pytest.approx(1.0) and r.n_pairs == 3


# --------------------------------------------------------------------------- deletion curve


def test_deletion_curve_known_answer():
    model = BrightnessActor()
    vals = (np.arange(16)[::-1] * 10 + 5).astype(np.uint8).reshape(4, 4)
    vals = np.random.default_rng(0).permutation(vals.ravel()).reshape(4, 4)
    frame = np.repeat(vals[:, :, None], 3, axis=2)
    cam = vals.astype(float)                           # delete brightest first
    c = gradcam.deletion_curve(model, frame, cam, steps=4, baseline=0)
    np.testing.assert_allclose(c.fractions, [0, 0.25, 0.5, 0.75, 1.0])
    srt = np.sort(vals.ravel())[::-1].astype(float)
    want = [np.tanh(-srt[n:].sum() / 255.0 / 16) for n in (0, 4, 8, 12, 16)]
    np.testing.assert_allclose(c.actions, want, rtol=1e-5, atol=1e-6)
    assert np.all(np.diff(c.actions) > 0)               # removing slow-down pixels speeds up
    med = gradcam.deletion_curve(model, frame, cam, steps=2)
    np.testing.assert_allclose(med.actions[-1], np.tanh(-float(np.median(vals).astype(np.uint8)) / 255.0),
                               rtol=1e-5)
