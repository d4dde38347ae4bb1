"""Grad-CAM of one scalar decision of a CNN: the method itself.

Grad-CAM (Selvaraju et al., ICCV 2017) explains one scalar decision of a CNN. Here the
scalar is the actor's raw speed decision before the squashing tanh,
``u = actor.pre_tanh(obs)`` (the Grad-CAM paper likewise uses the pre-softmax class
score). With ``A^k`` the k-th feature map of the hooked layer (the last conv layer,
``actor.last_conv``)::

    alpha_k = 1/(h*w) * sum_ij  du / dA^k_ij            (one weight per channel)
    M       = sum_k alpha_k A^k                          (signed map, h x w)
    map     = bilinear_upsample(M, frame size)           (align_corners=False)

The signed map is kept. With one scalar output, a region that *slows the robot down*
has a negative contribution, so the usual final ReLU would delete exactly the people we
want to see. Both directions are provided:

* :func:`speed_up` ``= relu(map)``  (the usual Grad-CAM map for "drive faster"),
* :func:`slow_down` ``= relu(-map)`` (the counterfactual form of Selvaraju et al.,
  i.e. Grad-CAM of ``-u``).

The patrol paper mentions neither the ReLU nor the counterfactual form; both are our
reading of the Grad-CAM paper. Values are returned raw (no per-map normalisation):
normalising each map to [0, 1] would hide saturation.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Mapping
from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["GradCAMResult", "gradcam", "gradcam_full", "speed_up", "slow_down", "model_input",
           "image_of", "rows_of"]


# --------------------------------------------------------------------------- Grad-CAM core


@dataclass
class GradCAMResult:
    """Everything one Grad-CAM call computes. All arrays are float32 numpy on the CPU.

    maps:        (B, H, W) signed maps upsampled to frame size (raw values).
    maps_lowres: (B, h, w) signed maps at the hooked layer's resolution.
    alpha:       (B, K) channel weights, spatial mean of d target / d A^k.
    target:      (B,) the explained scalar per frame (default: pre-tanh speed decision u).
    """

    maps: np.ndarray
    maps_lowres: np.ndarray
    alpha: np.ndarray
    target: np.ndarray


def _resolve_layer(model: nn.Module, layer: nn.Module | str | None) -> nn.Module:
    if layer is None:
        if not hasattr(model, "last_conv"):
            raise ValueError("layer=None needs model.last_conv; pass the layer (module or "
                             "submodule name) to hook")
        return model.last_conv
    if isinstance(layer, str):
        return model.get_submodule(layer)
    return layer


def _as_tensor(frames: Any, device: torch.device) -> torch.Tensor:
    if isinstance(frames, np.ndarray):
        frames = torch.from_numpy(np.ascontiguousarray(frames))
    elif not isinstance(frames, torch.Tensor):
        frames = torch.as_tensor(np.asarray(frames))
    if frames.is_inference():  # created under torch.inference_mode(): cannot enter autograd
        with torch.inference_mode(False):
            frames = frames.clone()
    return frames.to(device)


def _model_device(model: nn.Module) -> torch.device:
    for p in model.parameters():
        return p.device
    return torch.device("cpu")


def model_input(model: nn.Module, frames: Any):
    """``frames`` (numpy, torch or a nested sequence) as a tensor on ``model``'s device, or a
    dict of such (an observation of PatrolAisle-v1) as a dict of tensors; a tensor made under
    ``torch.inference_mode()`` is cloned so that autograd can use it."""
    device = _model_device(model)
    if isinstance(frames, Mapping):
        return {k: _as_tensor(v, device) for k, v in frames.items()}
    return _as_tensor(frames, device)


def image_of(x):
    """The (B,H,W,C) camera images of a model input: the input itself, or its ``"image"``."""
    return x["image"] if isinstance(x, Mapping) else x


def rows_of(x, s: slice):
    """Rows `s` of a model input: of the images, or of every entry of a dict."""
    return {k: v[s] for k, v in x.items()} if isinstance(x, Mapping) else x[s]


def _gradcam_chunk(model, layer, x, target, out_size):
    captured: list[torch.Tensor] = []

    def hook(_module, _inputs, output):
        if not isinstance(output, torch.Tensor) or output.ndim != 4:
            raise ValueError("the hooked layer must output one (B,K,h,w) tensor, got "
                             f"{type(output).__name__} {getattr(output, 'shape', '')}")
        if captured:
            raise RuntimeError("the hooked layer ran more than once in one target "
                               "evaluation; Grad-CAM needs a single A per frame")
        # Our own leaf copy of A: its values cannot be changed by a later in-place op
        # (e.g. ReLU(inplace=True) after a conv), it requires grad even if every
        # parameter is frozen, and backward stops here (nothing below it is needed).
        a = output.detach().clone().requires_grad_(True)
        captured.append(a)
        # Downstream layers get a *separate* tensor (a non-leaf, so in-place ops on it
        # are legal); its gradient flows back into `a` unchanged.
        return a.clone()

    handle = layer.register_forward_hook(hook)
    try:
        t = target(x)
    finally:
        handle.remove()
    if not captured:
        raise RuntimeError("the hooked layer was not called while computing the target; "
                           "is it part of the model's forward?")
    a = captured[0]
    t = torch.as_tensor(t)
    bsz = image_of(x).shape[0]
    if t.numel() != bsz:
        raise ValueError(f"target must give one scalar per frame ((B,) or (B,1)); "
                         f"got shape {tuple(t.shape)} for B={bsz}")
    t = t.reshape(bsz)
    # Frames are independent in eval mode, so d(sum_b t_b)/dA_b = dt_b/dA_b exactly.
    # autograd.grad w.r.t. A only: no .grad is accumulated on any parameter.
    (grad,) = torch.autograd.grad(t.sum(), a)
    a = a.detach()
    alpha = grad.mean(dim=(2, 3))                              # (B, K)
    cam = torch.einsum("bk,bkhw->bhw", alpha, a)              # (B, h, w)
    up = F.interpolate(cam[:, None], size=out_size, mode="bilinear",
                       align_corners=False)[:, 0]             # (B, H, W)
    return up, cam, alpha, t.detach()


def gradcam_full(model: nn.Module, layer: nn.Module | str | None, frames: Any,
                 target: Callable[[torch.Tensor], torch.Tensor] | None = None, *,
                 batch_size: int = 256, out_size: tuple[int, int] | None = None
                 ) -> GradCAMResult:
    """Signed Grad-CAM maps for a batch of frames, with the intermediate quantities.

    Args:
        model: the network (e.g. ``patrolbook.nets.Actor``).
        layer: module to hook (its forward output is A, shape (B,K,h,w)), a submodule
            name, or ``None`` for ``model.last_conv``.
        frames: (B,H,W,3) uint8 (or float) frames, numpy or torch, as the model takes them;
            or a dict of batched arrays with the frames under ``"image"`` (PatrolAisle-v1's
            observation: ``{"image": (B,H,W,3), "speed": (B,1)}``), chunked row by row.
        target: callable ``frames -> (B,)`` or ``(B,1)`` tensor, the scalar to explain;
            default ``model.pre_tanh`` (the speed decision before tanh). It must run the
            hooked layer exactly once.
        batch_size: frames per forward/backward pass (bounds memory; results do not
            depend on it, frames being independent).
        out_size: (H, W) to upsample to; default ``frames.shape[1:3]``.

    Returns:
        :class:`GradCAMResult` of float32 numpy arrays, raw (unnormalised) values.

    The model is evaluated in eval mode (dropout off, batch norm on running statistics,
    which is what makes frames of a batch independent). Every submodule's train/eval
    flag is restored afterwards, parameters' ``requires_grad`` flags are never touched
    and no parameter gradient is accumulated (``torch.autograd.grad`` is taken w.r.t.
    the captured activation only). The hook is removed after every call, also when the
    target raises. Works under an outer ``torch.no_grad()``.
    """
    layer = _resolve_layer(model, layer)
    if target is None:
        if not hasattr(model, "pre_tanh"):
            raise ValueError("target=None needs model.pre_tanh; pass target=callable")
        target = model.pre_tanh
    x_all = model_input(model, frames)
    images = image_of(x_all)
    if images.ndim != 4:
        raise ValueError(f"frames must be batched (B,H,W,C), got shape {tuple(images.shape)}; "
                         "for one frame use frames[None]")
    if isinstance(x_all, Mapping) and any(v.shape[0] != images.shape[0] for v in x_all.values()):
        raise ValueError("every entry of a dict input needs one row per frame, got "
                         f"{ {k: tuple(v.shape) for k, v in x_all.items()} }")
    if out_size is None:
        out_size = (int(images.shape[1]), int(images.shape[2]))
    modes = [(m, m.training) for m in model.modules()]
    outs: list[tuple[torch.Tensor, ...]] = []
    try:
        model.eval()
        with torch.enable_grad():
            for s in range(0, images.shape[0], batch_size):
                outs.append(_gradcam_chunk(model, layer, rows_of(x_all, slice(s, s + batch_size)),
                                           target, out_size))
    finally:
        for m, was_training in modes:
            m.training = was_training
    if not outs:
        raise ValueError("gradcam: no frames given")
    cat = [torch.cat([o[i] for o in outs]).to("cpu", torch.float32).numpy() for i in range(4)]
    return GradCAMResult(maps=cat[0], maps_lowres=cat[1], alpha=cat[2], target=cat[3])


def gradcam(model: nn.Module, layer: nn.Module | str | None, frames: Any,
            target: Callable[[torch.Tensor], torch.Tensor] | None = None, *,
            batch_size: int = 256) -> np.ndarray:
    """Signed Grad-CAM maps, (B,H,W) float32 numpy at frame resolution, raw values.

    Positive values push the speed decision up, negative values push it down. See
    :func:`gradcam_full` for the arguments and for the feature-resolution maps, channel
    weights and target values; :func:`speed_up` / :func:`slow_down` for the two halves.
    """
    return gradcam_full(model, layer, frames, target, batch_size=batch_size).maps


def speed_up(cam):
    """``relu(map)``: where the image pushes the speed decision up.

    This is the standard Grad-CAM map (ReLU of the weighted sum). The patrol paper does
    not say whether it applies a ReLU.
    """
    return np.maximum(cam, 0) if isinstance(cam, np.ndarray) else torch.relu(cam)


def slow_down(cam):
    """``relu(-map)``: where the image pushes the speed decision down.

    The counterfactual form of Selvaraju et al. (Grad-CAM of the negated target). With a
    single scalar output, people who slow the robot have negative contributions and the
    plain ReLU would remove them. The patrol paper mentions neither the ReLU nor this form.
    """
    return np.maximum(-cam, 0) if isinstance(cam, np.ndarray) else torch.relu(-cam)
