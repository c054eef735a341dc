"""The colour encoder of SPD / SGPA: a pyramid scene parsing network (PSPNet; Zhao et al.,
CVPR 2017) on a dilated ResNet-18 (He et al., CVPR 2016) with no batch normalisation,
trained from scratch (as in SPD, Tian et al., ECCV 2020, and SGPA, Chen & Dou, ICCV 2021).

Input: an RGB crop (B, 3, H, W), H and W multiples of 8. The backbone has output stride 8
(the last two stages are dilated 2 and 4 instead of strided), the pyramid pools bins
1/2/3/6, and three x2 bilinear upsamplings bring the map back to (H, W): the output is a
per-pixel feature (B, out_dim, H, W). At the default width (64) and out_dim (32) the network
has 13.98 M parameters, the count of the public SPD / SGPA code.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


def _conv3x3(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False)


class BasicBlock(nn.Module):
    """ResNet basic block without normalisation: relu(conv(relu(conv(x))) + shortcut(x))."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = _conv3x3(c_in, c_out, stride=stride, dilation=dilation)
        self.conv2 = _conv3x3(c_out, c_out, dilation=dilation)
        self.shortcut = None
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.conv2(F.relu(self.conv1(x)))
        return F.relu(out + (x if self.shortcut is None else self.shortcut(x)))


class DilatedResNet18(nn.Module):
    """ResNet-18 (2, 2, 2, 2 blocks) with output stride 8: stages 3 and 4 keep the resolution
    and dilate 2 and 4 (the second block of each; the first, which changes the width, is not
    dilated, as in the reference code). Widths w, 2w, 4w, 8w (w = 64 is ResNet-18)."""

    def __init__(self, width: int = 64) -> None:
        super().__init__()
        w = width
        self.stem = nn.Conv2d(3, w, 7, stride=2, padding=3, bias=False)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        spec = [(w, w, 1, 1), (w, 2 * w, 2, 1), (2 * w, 4 * w, 1, 2), (4 * w, 8 * w, 1, 4)]
        self.stages = nn.ModuleList(
            nn.Sequential(BasicBlock(a, b, stride, 1), BasicBlock(b, b, 1, dil)) for a, b, stride, dil in spec)
        self.out_dim = 8 * w
        for m in self.modules():
            if isinstance(m, nn.Conv2d):  # He init by fan-out: no normalisation to rescue the scale
                n = m.kernel_size[0] * m.kernel_size[1] * m.out_channels
                m.weight.data.normal_(0.0, math.sqrt(2.0 / n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.pool(F.relu(self.stem(x)))
        for stage in self.stages:
            x = stage(x)
        return x


class PyramidPooling(nn.Module):
    """Average-pool to each bin size, 1x1 conv to feat_dim / len(bins), ReLU, upsample back
    (bilinear, align corners), concatenated to the input: 2 * feat_dim channels."""

    def __init__(self, feat_dim: int, bins: tuple[int, ...] = (1, 2, 3, 6)) -> None:
        super().__init__()
        self.bins = tuple(bins)
        reduced = feat_dim // len(self.bins)
        self.convs = nn.ModuleList(nn.Conv2d(feat_dim, reduced, 1, bias=False) for _ in self.bins)
        self.out_dim = feat_dim + reduced * len(self.bins)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        parts = [x]
        for size, conv in zip(self.bins, self.convs):
            y = F.relu(conv(F.adaptive_avg_pool2d(x, size)))
            parts.append(F.interpolate(y, size=(h, w), mode="bilinear", align_corners=True))
        return torch.cat(parts, dim=1)


class Upsample(nn.Module):
    """x2 bilinear upsampling, 3x3 conv, PReLU."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, padding=1)
        self.act = nn.PReLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        return self.act(self.conv(x))


class PSPNet(nn.Module):
    """(B, 3, H, W) -> (B, out_dim, H, W) per-pixel colour features (H, W multiples of 8)."""

    def __init__(self, width: int = 64, out_dim: int = 32, bins: tuple[int, ...] = (1, 2, 3, 6),
                 dropout: float = 0.15) -> None:
        super().__init__()
        w = width
        self.backbone = DilatedResNet18(w)
        self.psp = PyramidPooling(self.backbone.out_dim, bins)
        self.drop = nn.Dropout2d(p=dropout)
        self.up1 = Upsample(self.psp.out_dim, 4 * w)
        self.up2 = Upsample(4 * w, w)
        self.up3 = Upsample(w, w)
        self.final = nn.Conv2d(w, out_dim, 1)
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        if h % 8 or w % 8:
            raise ValueError(f"PSPNet needs a crop whose sides are multiples of 8, got {h}x{w}")
        p = self.psp(self.backbone(x))
        p = self.drop(self.up1(p))
        p = self.drop(self.up2(p))
        return self.final(self.up3(p))
