"""Small actors with known answers, shared by the Grad-CAM and explanation tests."""

import torch
from torch import nn


class BrightnessActor(nn.Module):
    """u = -mean brightness: each bright pixel slows the robot down by its brightness, so a
    person's effect on u is exactly their summed brightness / (pixels x 255)."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 1, 1, bias=False)
        with torch.no_grad():
            self.conv.weight.fill_(1 / 3)

    @property
    def last_conv(self):
        return self.conv

    def pre_tanh(self, obs):
        x = torch.as_tensor(obs).permute(0, 3, 1, 2).to(torch.float32) / 255.0
        return -self.conv(x).mean(dim=(1, 2, 3))[:, None]

    def forward(self, obs):
        return torch.tanh(self.pre_tanh(obs))
