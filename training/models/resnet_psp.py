"""A dilated ResNet-18 (He et al., CVPR 2016) with a pyramid pooling head (PSPNet, Zhao et al.,
CVPR 2017) giving per-pixel features at the crop resolution: the CNN of the RGB estimators
(FAP-Net's per-pixel feature extractor; SPD / SGPA / DPDN use the same family).

Hand-written because torchvision is not a dependency. Layers 3 and 4 are dilated (2, 4)
instead of strided, so the backbone has stride 8; the PSP head pools the 512-channel map at
bins (1, 2, 3, 6), fuses them and upsamples back to the input size in three x2 steps.
Input (B, 3, H, W) in [0, 1] (H, W multiples of 8); output (B, out_channels, H, W).
"""
from __future__ import annotations

import itertools

import torch
from torch import nn
from torch.nn import functional as F


class BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, dilation, dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, dilation, dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return torch.relu(out + (x if self.down is None else self.down(x)))


class ResNetPSP(nn.Module):
    """Dilated ResNet-18 + PSP head; ``base`` = width of the first stage (64 in ResNet-18)."""

    def __init__(self, out_channels: int = 128, base: int = 64, psp_channels: int = 1024,
                 bins: tuple[int, ...] = (1, 2, 3, 6)) -> None:
        super().__init__()
        w = [base, 2 * base, 4 * base, 8 * base]
        self.stem = nn.Sequential(nn.Conv2d(3, w[0], 7, 2, 3, bias=False), nn.BatchNorm2d(w[0]), nn.ReLU(),
                                  nn.MaxPool2d(3, 2, 1))
        self.layers = nn.Sequential(
            nn.Sequential(BasicBlock(w[0], w[0]), BasicBlock(w[0], w[0])),
            nn.Sequential(BasicBlock(w[0], w[1], stride=2), BasicBlock(w[1], w[1])),
            nn.Sequential(BasicBlock(w[1], w[2], dilation=2), BasicBlock(w[2], w[2], dilation=2)),
            nn.Sequential(BasicBlock(w[2], w[3], dilation=4), BasicBlock(w[3], w[3], dilation=4)),
        )
        self.bins = bins
        self.stages = nn.ModuleList(nn.Conv2d(w[3], w[3], 1, bias=False) for _ in bins)
        self.bottleneck = nn.Sequential(nn.Conv2d(w[3] * (len(bins) + 1), psp_channels, 1), nn.ReLU())
        up = [psp_channels, psp_channels // 4, psp_channels // 16, psp_channels // 16]
        self.up = nn.ModuleList(nn.Sequential(nn.Conv2d(a, b, 3, padding=1), nn.PReLU()) for a, b in itertools.pairwise(up))
        self.out = nn.Conv2d(up[-1], out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        H, W = x.shape[-2:]
        f = self.layers(self.stem(x))
        h, w = f.shape[-2:]
        pyramid = [F.interpolate(stage(F.adaptive_avg_pool2d(f, b)), size=(h, w), mode="bilinear", align_corners=False)
                   for b, stage in zip(self.bins, self.stages)]
        p = self.bottleneck(torch.cat([*pyramid, f], dim=1))
        for layer in self.up:
            p = layer(F.interpolate(p, scale_factor=2, mode="bilinear", align_corners=False))
        if p.shape[-2:] != (H, W):
            p = F.interpolate(p, size=(H, W), mode="bilinear", align_corners=False)
        return self.out(p)
